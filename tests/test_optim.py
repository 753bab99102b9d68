"""The optim operator: its convex program keeps its limits, it relieves a congested case14
state, a solver failure is do nothing, and the same state gives the same action."""

from __future__ import annotations

import numpy as np
import pytest

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.controllers import resolve_controller
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.planners import optim
from hierzoo.predict.dc_opf import DispatchProblem, solve_dispatch
from hierzoo.predict.simulation import predict


def _three_buses(lower: np.ndarray, upper: np.ndarray) -> DispatchProblem:
    """Two generators (+1) and a storage unit (-1) under two lines; line 0 carries 80 MW
    over a 60 MW limit, generator 1 relieves it (-1 MW/MW), generator 0 loads it."""
    sensitivity = np.array([[0.5, -1.0, 0.0], [0.2, 0.3, -0.4]])
    return DispatchProblem(sensitivity=sensitivity, base_flow=np.array([80.0, 10.0]),
                           limit=np.array([60.0, 50.0]), monitored=np.array([True, True]),
                           lower=lower, upper=upper, balance=np.array([1.0, 1.0, -1.0]))


def test_program_keeps_its_bounds_balance_and_line_limits():
    problem = _three_buses(np.array([-40.0, -5.0, -20.0]), np.array([40.0, 30.0, 20.0]))
    solution = solve_dispatch(problem, np.zeros(3), np.full(3, 0.03), margin=0.9,
                              flow_weight=1000.0)  # the limits nearly hard, as when recovering
    assert solution is not None
    x = solution.controls
    assert (x >= problem.lower - 1e-6).all() and (x <= problem.upper + 1e-6).all()
    assert abs(problem.balance @ x) < 1e-5
    assert np.allclose(solution.flow, problem.base_flow + problem.sensitivity @ x)
    assert (np.abs(solution.flow) <= 0.9 * problem.limit + 0.01).all()  # feasible: no overload
    assert solution.flow[0] < 80.0 and x[1] > 0  # it used the relieving generator


def test_program_that_cannot_relieve_stays_within_bounds():
    tight = _three_buses(np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0]))
    solution = solve_dispatch(tight, np.zeros(3), np.full(3, 0.03), margin=0.9)
    assert solution is not None
    assert (np.abs(solution.controls) <= 1.0 + 1e-6).all()
    assert solution.flow[0] > 0.9 * 60.0  # the overload stays, only reduced
    assert solution.flow[0] < 80.0


def test_infeasible_program_is_none_and_bad_bounds_are_an_error():
    # every control adds generation and each must add at least 1 MW: no balance exists
    problem = DispatchProblem(np.zeros((1, 2)), np.zeros(1), np.ones(1), np.array([True]),
                              np.ones(2), np.full(2, 2.0), np.ones(2))
    assert solve_dispatch(problem, np.zeros(2), np.ones(2), margin=0.9) is None
    with pytest.raises(ValueError, match="lower bound is above"):
        _three_buses(np.array([1.0, 0.0, 0.0]), np.zeros(3))


@pytest.fixture(scope="module")
def congested():
    """stress case 4 (0000@240, line 1 locked out): max ρ 1.26 at the first step."""
    spec = resolve_controller("optim")
    scen = get_scenario("stress")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 5}, **spec.env_kwargs())
    env.reset(seed=0, options=scen.reset_options(scen.episodes[4], 5))
    yield env
    env.close()


def test_optim_relieves_a_congested_case14_state(congested):
    obs = congested.grid_observation
    assert obs.rho.max() > 0.95
    planner = resolve_controller("optim").make_planner()
    choice = planner.act(congested.observe("planner_0"), congested.planner_context("planner_0"))
    assert choice == INTENTS.index("redispatch")
    assert planner.simulations == 2  # the do-nothing base, then the check
    action = congested.cycle.propose(obs, {"planner_0": choice}).action
    assert np.any(action.redispatch) or np.any(action.curtail_mw >= 0)
    noop = predict(obs, obs.action_helper({}))
    relieved = predict(obs, action)
    assert relieved.ok and relieved.max_rho < noop.max_rho - 0.01


def test_optim_is_deterministic_and_its_move_is_exposed(congested):
    obs = congested.grid_observation
    moves = [optim.optimal_redispatch(obs) for _ in range(2)]
    assert moves[0] is not None and moves[0] == moves[1]
    planners = [resolve_controller("optim").make_planner() for _ in range(2)]
    actions = []
    for planner in planners:
        choice = planner.act(congested.observe("planner_0"), congested.planner_context("planner_0"))
        actions.append(congested.cycle.propose(obs, {"planner_0": choice}).action)
    assert actions[0] == actions[1]



def test_a_move_of_injections_alone_is_of_the_redispatch_kind(congested):
    """Curtailment or storage without redispatch (optim's move can be either) is an
    injection move, offered as the redispatch intent, not a topology one."""
    from hierzoo.actions.intents import kind_of

    space = congested.grid_env.action_space
    renewable = int(np.flatnonzero(space.gen_renewable)[0])
    assert kind_of(space({"curtail": [(renewable, 0.5)]})) == "redispatch"
    assert kind_of(space({"set_bus": {"lines_or_id": [(0, 2)]}})) == "topology"
    assert kind_of(space({})) == "do_nothing"

def test_a_solver_failure_is_do_nothing(congested, monkeypatch):
    monkeypatch.setattr(optim, "solve_dispatch", lambda *args, **kwargs: None)
    planner = optim.OptimPlanner()
    choice = planner.act(congested.observe("planner_0"), congested.planner_context("planner_0"))
    assert choice == 0 and planner.solver_failures == 1
    assert optim.optimal_redispatch(congested.grid_observation) is None


class _Context:
    """What optim reads of a planner context, over a plain grid2op observation."""

    def __init__(self, obs):
        self.observation, self.offered = obs, {}
        self.zone = np.ones(obs.n_sub, bool)  # one planner: the whole grid
        self.zone_lines = np.arange(obs.n_line)

    def do_nothing(self):
        return self.observation.action_helper({})

    def offer(self, intent, proposal):
        self.offered[intent] = proposal


def test_optim_recovers_the_reference_state_when_safe_and_is_quiet_there():
    import grid2op
    from lightsim2grid import LightSimBackend

    env = grid2op.make("l2rpn_case14_sandbox", test=True, backend=LightSimBackend())
    try:
        obs = env.reset(seed=0, options={"time serie id": 0})
        planner, view = optim.OptimPlanner(), {"action_mask": np.ones(len(INTENTS), np.int8)}
        assert obs.rho.max() < planner.settings.rho_safe
        assert planner.act(view, _Context(obs)) == 0 and planner.simulations == 0
        gens = np.flatnonzero(env.gen_redispatchable)[:2]
        obs, *_ = env.step(env.action_space({"redispatch": [(int(gens[0]), 4.0),
                                                            (int(gens[1]), -4.0)]}))
        assert np.abs(obs.target_dispatch).sum() > 7.0 and obs.rho.max() < 0.85
        context = _Context(obs)
        assert planner.act(view, context) == INTENTS.index("redispatch")
        back = context.offered["redispatch"].action.redispatch
        assert np.abs(obs.target_dispatch + back).sum() < np.abs(obs.target_dispatch).sum() - 1.0
    finally:
        env.close()
