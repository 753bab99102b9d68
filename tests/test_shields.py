"""Safety as an invariant: thousands of adversarial steps, checked by independent simulation."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CASE14, run_cycles

import hierzoo
from hierzoo.actions.intents import Proposal
from hierzoo.planner import Planner
from hierzoo.planners.scripted import RandomPlanner
from hierzoo.predict import simulation
from hierzoo.predict.screening import LineScreen
from hierzoo.predict.simulation import predict
from hierzoo.shields import (
    NOT_PREDICTED,
    CBFShield,
    ProjectionShield,
    Shield,
    SimulateShield,
    Verdict,
    is_do_nothing,
)
from hierzoo.shields.projection import distance


class OverloadSeeker(Planner):
    """Adversary: always switches off the most loaded line it may switch off."""

    def act(self, observation, context):
        mask, layout = observation["action_mask"], context.layout
        for line in np.argsort(-context.observation.rho):
            if mask[layout.disconnect(line)]:
                return layout.disconnect(line)
        return 0


def drive(shield, planner, cycles, check, grid=CASE14, seed=0):
    env = hierzoo.env(grid=grid, mode="flat", shield=shield, max_steps=200)
    env.reset(seed=seed)
    seen = {"cycles": 0, "vetoes": 0}

    def on_cycle(raw, proposal, verdict, _action):
        seen["cycles"] += 1
        seen["vetoes"] += verdict.vetoed
        check(raw, proposal, verdict)

    total = 0
    while total < cycles:
        total += run_cycles(env, planner, cycles - total, on_cycle)
        env.reset()
    return seen


def test_simulate_shield_never_executes_a_predicted_overload():
    def check(raw, proposal, verdict):
        if verdict.vetoed:
            assert is_do_nothing(verdict.action)
            return
        assert verdict.proposal_rho <= 0.98 or is_do_nothing(proposal.action)
        if not is_do_nothing(verdict.action):  # re-simulate independently of the shield
            pred = predict(raw.grid_observation, verdict.action)
            assert pred.ok and pred.max_rho <= 0.98

    seen = drive("simulate", RandomPlanner(seed=1), 1000, check)
    seen_adv = drive("simulate", OverloadSeeker(), 300, check)
    assert seen["cycles"] == 1000 and seen_adv["cycles"] == 300
    assert seen["vetoes"] > 50 and seen_adv["vetoes"] > 50  # the adversaries were dangerous


@pytest.mark.parametrize("shield", ["projection", "cbf"])
def test_projection_is_never_less_safe_than_the_proposal(shield):
    def check(raw, proposal, verdict):
        assert verdict.executed_rho <= verdict.proposal_rho
        if verdict.vetoed:
            pred = predict(raw.grid_observation, verdict.action)
            assert pred.max_rho == pytest.approx(verdict.executed_rho)

    seen = drive(shield, RandomPlanner(seed=2), 400, check)
    assert seen["vetoes"] > 20


def test_projection_prefers_fewest_changes():
    env = hierzoo.env(grid=CASE14, mode="flat", shield="projection")
    env.reset(seed=0)
    raw = env.unwrapped
    g = raw.grounder
    a, b = g.line_action(3, -1), g.line_action(5, -1)
    assert distance(a, a) == 0
    assert distance(a, g.do_nothing()) == 1
    assert distance(a, b) == 2


def _failing(how):
    """A replacement for one-step simulation that fails in the way asked."""
    real = simulation.simulate_step

    def simulate_step(obs, action):
        if how == "raise":
            raise RuntimeError("injected failure")
        sim_obs, r, done, info = real(obs, action)
        if how == "diverge":
            return sim_obs, r, True, {**info, "exception": [RuntimeError("diverged")]}
        sim_obs.rho[:] = np.nan
        return sim_obs, r, False, info
    return simulate_step


@pytest.mark.parametrize("how", ["raise", "diverge", "nan"])
@pytest.mark.parametrize("cls", [SimulateShield, ProjectionShield, CBFShield])
def test_failing_simulation_counts_as_unsafe(how, cls, monkeypatch):
    env = hierzoo.env(grid=CASE14, mode="flat", shield=cls(), batched=True)
    monkeypatch.setattr(simulation, "simulate_step", _failing(how))
    # the batched screen solves its own power flows: make those fail the same way
    if how == "raise":
        monkeypatch.setattr(LineScreen, "_run", lambda *a, **k: 1 / 0)
        monkeypatch.setattr(LineScreen, "base", lambda *a, **k: 1 / 0)
    else:
        monkeypatch.setattr(LineScreen, "_run", lambda self, obs, lines, reco: np.full(len(lines), np.nan))
        monkeypatch.setattr(LineScreen, "base", lambda self, obs: None)  # no usable base
    env.reset(seed=0)
    raw = env.unwrapped
    obs = raw.grid_observation
    assert not predict(obs, raw.grounder.line_action(0, -1)).ok
    proposal = Proposal(raw.grounder.line_action(0, -1), "disconnect_line", 0)
    decision = raw.cycle.check(obs, proposal)
    verdict = decision.verdict
    assert not decision.failure and verdict.vetoed and verdict.proposal_rho == float("inf")
    assert is_do_nothing(verdict.action)


def test_grounding_prediction_is_reused_by_the_shield():
    env = hierzoo.env(grid=CASE14, mode="hierarchical", shield="simulate")
    env.reset(seed=0)
    raw = env.unwrapped
    proposal = raw.grounder.ground(raw.grid_observation, "disconnect_line")
    # 16 candidates at most, plus the batched screen's own do-nothing base power flow
    assert proposal.prediction is not None and 1 <= proposal.simulations <= 16 + 1
    verdict = raw.cycle.check(raw.grid_observation, proposal).verdict
    assert verdict.proposal_rho == proposal.prediction.max_rho
    assert verdict.simulations == (1 if verdict.vetoed else 0)


def test_projection_corrects_an_unsafe_do_nothing():
    """Locked outage of line 17 at the start of chronic 0: do nothing overloads the grid."""
    found = 0
    for shield in ("projection", "cbf"):
        env = hierzoo.env(grid=CASE14, mode="hierarchical", shield=shield, locked_outages=True,
                          max_steps=30)
        env.reset(seed=0, options={"time serie id": 0, "outage_lines": [17]})
        raw = env.unwrapped
        for _ in range(30):
            env.step(0)  # the planner proposes do nothing
            verdict = raw.shield_verdict
            if verdict.vetoed:
                found += 1
                assert verdict.replaced and not is_do_nothing(verdict.action)
                assert verdict.executed_rho < verdict.proposal_rho
            env.step(int(np.flatnonzero(env.observe("shield_0")["action_mask"])[0]))
            if not env.agents or raw.terminations["shield_0"] or raw.truncations["shield_0"]:
                break
    assert found > 0


def test_safer_keeps_improvements_and_vetoes_the_rest():
    def check(raw, proposal, verdict):
        if not verdict.vetoed and not is_do_nothing(proposal.action):
            # kept: predicted safe, or predicted less loaded than doing nothing
            if verdict.proposal_rho > 0.98:
                noop = predict(raw.grid_observation, raw.grounder.do_nothing())
                assert verdict.proposal_rho < noop.max_rho
        if verdict.vetoed:
            assert is_do_nothing(verdict.action) and verdict.executed_rho <= verdict.proposal_rho

    seen = drive("safer", RandomPlanner(seed=4), 300, check)
    assert seen["vetoes"] > 10


def test_an_action_simulated_as_ambiguous_is_still_refused_by_the_grid():
    """grid2op marks an action checked even when its check found it ambiguous; a shield that
    simulated one and (wrongly) let it through must still see the grid refuse it."""

    class LetsAmbiguousThrough(Shield):
        name = "lets-ambiguous-through"

        def check(self, obs, proposal):
            space = self.grounder.space
            gen = int(np.flatnonzero(space.gen_redispatchable)[0])
            beyond = self.grounder.redispatch_action(gen, float(space.gen_max_ramp_up[gen]) + 50)
            pred = predict(obs, beyond)  # simulate finds it ambiguous: unsafe
            assert not pred.ok
            return Verdict(beyond, True, True, NOT_PREDICTED, pred.max_rho, 1)

    env = hierzoo.env(grid=CASE14, mode="hierarchical", shield=LetsAmbiguousThrough(),
                      max_steps=3)
    env.reset(seed=0)
    env.step(0)
    assert env.observe("shield_0")["action_mask"].tolist() == [0, 0, 1]
    env.step(2)  # the replacement runs
    raw = env.unwrapped
    assert raw.last_grid_info["is_ambiguous"]  # refused by grid2op's own check
    assert env.infos["planner_0"]["illegal"] == 1.0
    assert not np.abs(raw.grid_observation.actual_dispatch).any()  # nothing redispatched
