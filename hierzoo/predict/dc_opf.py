"""The convex program that sizes redispatch, curtailment and storage on a DC model.

Controls ``x`` (MW): a redispatch per generator (+ produces more), a curtailment per
renewable (+ removes output) and a storage move per unit (+ charges). Each moves the line
flows linearly, ``f = base_flow + sensitivity @ x``, and together they stay balanced
(``balance @ x = 0``: what generators add, loads and storage take). The program is

    minimise   flow_weight · Σ_l overload_l²  +  Σ_i weight_i · (x_i − target_i)²
    subject to lower ≤ x ≤ upper,  balance @ x = 0,
               |f_l| ≤ margin · limit_l + overload_l,  overload ≥ 0   (monitored lines)

a quadratic program (convex), solved by cvxpy with OSQP, then CLARABEL, then SCS. Relieving
an overload is ``target = 0`` with small weights (move as little as needed); going back to
the reference state is ``target`` = the moves that undo today's dispatch with a large
``flow_weight`` (undo only what keeps the lines within their margin). Overloads are soft so
that the program always has a solution; an answer the solvers do not call optimal is None.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

#: Solvers tried in order (all ship with cvxpy 1.9.4).
SOLVERS = ("OSQP", "CLARABEL", "SCS")


@dataclass(frozen=True)
class DispatchProblem:
    """One state's program data; every array is float, sized by controls or by lines."""

    sensitivity: np.ndarray
    """(n_line, n_control) MW of flow per MW of control."""
    base_flow: np.ndarray
    """(n_line,) active flows (MW) the controls move from."""
    limit: np.ndarray
    """(n_line,) MW limits of the lines."""
    monitored: np.ndarray
    """(n_line,) bool: lines whose limit is a constraint."""
    lower: np.ndarray
    upper: np.ndarray
    balance: np.ndarray
    """(n_control,) +1 for a control that adds generation, -1 for one that removes it."""

    def __post_init__(self) -> None:
        n_line, n_control = self.sensitivity.shape
        if not (self.lower <= self.upper + 1e-9).all():
            raise ValueError("dispatch problem: a lower bound is above its upper bound")
        for name, size in (("base_flow", n_line), ("limit", n_line), ("monitored", n_line),
                           ("lower", n_control), ("upper", n_control), ("balance", n_control)):
            if np.shape(getattr(self, name)) != (size,):
                raise ValueError(f"dispatch problem: {name} should have shape ({size},)")


@dataclass(frozen=True)
class DispatchSolution:
    controls: np.ndarray
    """(n_control,) MW."""
    flow: np.ndarray
    """(n_line,) the DC model's flows after the controls."""
    solver: str


def solve_dispatch(problem: DispatchProblem, target: np.ndarray, weight: np.ndarray,
                   margin: float, flow_weight: float = 1.0) -> DispatchSolution | None:
    """The program's optimum, or None when no solver reports an optimal solution."""
    n_control = problem.lower.size
    x = cp.Variable(n_control)
    lines = np.flatnonzero(problem.monitored)
    flow = problem.base_flow[lines] + problem.sensitivity[lines] @ x
    over = cp.Variable(lines.size, nonneg=True)
    cap = margin * problem.limit[lines]
    constraints = [x >= problem.lower, x <= problem.upper, problem.balance @ x == 0,
                   flow <= cap + over, flow >= -cap - over]
    cost = (flow_weight * cp.sum_squares(over)
            + cp.sum(cp.multiply(np.asarray(weight, float), cp.square(x - target))))
    program = cp.Problem(cp.Minimize(cost), constraints)
    for solver in SOLVERS:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                program.solve(solver=solver)
        except (cp.error.SolverError, ValueError, ArithmeticError):
            continue
        if program.status == cp.OPTIMAL and x.value is not None and np.isfinite(x.value).all():
            controls = np.clip(np.asarray(x.value, float), problem.lower, problem.upper)
            return DispatchSolution(controls, problem.base_flow + problem.sensitivity @ controls,
                                    solver)
    return None
