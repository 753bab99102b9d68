"""Shields by short name, or any :class:`Shield` instance you bring.

| name | what it does |
|---|---|
| ``none`` | pass-through (ablations) |
| ``simulate`` | one-step simulate, veto to do-nothing above ρ_max (the paper's shield) |
| ``safer`` | like ``simulate``, but keeps a proposal predicted less loaded than doing nothing |
| ``projection`` | nearest safe action in a bounded neighbourhood (fewest changes) |
| ``cbf`` | discrete control-barrier condition h(s') ≥ (1 − α) h(s), then projection |
| ``lookahead`` | K forecast steps of the proposal then do-nothing (chained simulate) must stay safe |
| ``n1`` | the predicted state must survive every single-line outage of a bounded list (ρ ≤ 1) |
| ``lookahead_projection``, ``n1_projection`` | the same tests, searched over the projection neighbourhood too |
"""

from __future__ import annotations

from typing import Any

from hierzoo.shields.base import NOT_PREDICTED, Shield, Verdict, is_do_nothing
from hierzoo.shields.cbf import CBFShield
from hierzoo.shields.lookahead import LookaheadProjectionShield, LookaheadShield
from hierzoo.shields.n1 import N1ProjectionShield, N1Shield
from hierzoo.shields.none import NoShield
from hierzoo.shields.projection import ProjectionShield
from hierzoo.shields.safer import SaferShield
from hierzoo.shields.simulate import SimulateShield

SHIELDS: dict[str, type[Shield]] = {
    cls.name: cls for cls in (NoShield, SimulateShield, SaferShield, ProjectionShield, CBFShield,
                              LookaheadShield, LookaheadProjectionShield, N1Shield,
                              N1ProjectionShield)
}


def make_shield(spec: str | Shield | None, **kwargs: Any) -> Shield:
    """A shield from a short name (with constructor options) or a ready instance."""
    if spec is None:
        spec = "none"
    if isinstance(spec, Shield):
        return spec
    if isinstance(spec, type) and issubclass(spec, Shield):
        return spec(**kwargs)
    if isinstance(spec, str) and spec in SHIELDS:
        return SHIELDS[spec](**kwargs)
    raise ValueError(
        f"unknown shield {spec!r}: use one of {', '.join(SHIELDS)} or pass a Shield instance"
    )


__all__ = ["NOT_PREDICTED", "SHIELDS", "CBFShield", "LookaheadProjectionShield", "LookaheadShield",
           "N1ProjectionShield", "N1Shield", "NoShield",
           "ProjectionShield", "SaferShield", "Shield", "SimulateShield", "Verdict",
           "is_do_nothing", "make_shield"]
