"""``cbf``: a discrete control-barrier filter, h(s) = ρ_max − max ρ(s).

An action is admissible only if its one-step prediction keeps h(s') ≥ (1 − α)·h(s): away
from the limit the loading may grow by at most a fraction α of the remaining margin; past
the limit it must recover by that fraction. Inadmissible proposals are projected like the
``projection`` shield, with this test in place of ``max ρ ≤ ρ_max``.
"""

from __future__ import annotations

from grid2op.Observation import BaseObservation

from hierzoo.predict.simulation import Prediction
from hierzoo.shields.projection import ProjectionShield


class CBFShield(ProjectionShield):
    """Projection shield whose safe set is the discrete barrier condition."""

    name = "cbf"

    def __init__(self, rho_max: float = 0.98, alpha: float = 0.5, max_simulations: int = 16,
                 pool: int = 48):
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        super().__init__(rho_max, max_simulations, pool)
        self.alpha = alpha

    def is_safe(self, obs: BaseObservation, pred: Prediction) -> bool:
        if not pred.ok:
            return False
        h_now = self.rho_max - float(obs.rho.max())
        h_next = self.rho_max - pred.max_rho
        return h_next >= (1.0 - self.alpha) * h_now

    def __repr__(self) -> str:
        return f"CBFShield(rho_max={self.rho_max}, alpha={self.alpha})"
