"""The policy-guided search (the shipped hier.pt's planner): bounded, quiet out of danger,
sharing do nothing's prediction with the shield, configured by its checkpoint."""

from __future__ import annotations

import math

import pytest
import torch

import hierzoo
from hierzoo.actions.intents import INTENTS
from hierzoo.controllers import load_planner, resolve_controller
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.planners.guided import GuidedPlanner
from hierzoo.planners.policy import CheckpointError, PolicyPlanner, RowPolicy, save_checkpoint
from hierzoo.shields import NOT_PREDICTED


def _checkpoint(path, **keys):
    torch.manual_seed(0)
    net = RowPolicy()
    save_checkpoint(path, {"model": net.state_dict(), "config": net.config(),
                           "mode": "hierarchical", **keys})
    return path


def _play(planner, spec, episode=4, steps=15):
    """Play a stress episode; yield (obs, view, chosen intent, flows the planner spent,
    decision, grounding budget) at every step."""
    scen = get_scenario("stress")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": steps}, **spec.env_kwargs())
    env.reset(seed=0, options=scen.reset_options(scen.episodes[episode], steps))
    while not (env.terminations["shield_0"] or env.truncations["shield_0"]):
        obs, view = env.grid_observation, env.observe("planner_0")
        before = planner.simulations
        action = planner.act(view, env.planner_context("planner_0"))
        spent = planner.simulations - before
        env.step(action)
        yield obs, view, action, spent, env.decision, env.grounder.budget
        env.step(int(env.observe("shield_0")["action_mask"].argmax()))
    env.close()


def test_a_search_key_deploys_the_guided_planner_with_its_options(tmp_path):
    path = _checkpoint(tmp_path / "p.pt", search={"top_k": 2, "stop_below": 0.98,
                                                  "penalties": {"redispatch": 0.1}})
    planner = load_planner(path)
    assert isinstance(planner, GuidedPlanner)
    assert (planner.top_k, planner.stop_below) == (2, 0.98)
    assert planner.penalty == [0.1 if k == "redispatch" else 0.0 for k in INTENTS]
    assert resolve_controller("hier+safer", path).make_planner().top_k == 2
    plain = _checkpoint(tmp_path / "plain.pt")
    assert type(load_planner(plain)) is PolicyPlanner
    assert type(PolicyPlanner.from_checkpoint(path)) is PolicyPlanner  # the class it is asked


@pytest.mark.parametrize("search, problem", [({"top_k": 0}, "top_k must be"),
                                             ({"penalties": {"split": 1.0}}, "split"),
                                             ({"depth": 2}, "depth"), ("fast", "fast"),
                                             ({"forecast_search": {}}, "forecast_search"),
                                             ({"optimised": "yes"}, "optimised must be"),
                                             ({"top_k": 2.0}, "top_k must be an integer"),
                                             ({"rho_danger": "0.9"}, "rho_danger must be a finite"),
                                             ({"watch_above": math.nan}, "watch_above must be")])
def test_a_bad_search_key_is_one_clear_error(tmp_path, search, problem):
    path = _checkpoint(tmp_path / "bad.pt", search=search)
    with pytest.raises(CheckpointError, match=problem) as err:
        resolve_controller("hier+safer", path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("stop_below", [None, 5.0])
def test_the_search_is_bounded_and_only_in_danger(tmp_path, stop_below):
    path = _checkpoint(tmp_path / "p.pt", search={"top_k": 3, "stop_below": stop_below,
                                                  "penalties": {"redispatch": math.inf}})
    spec = resolve_controller("hier+safer", path)
    planner = spec.make_planner()
    in_danger = 0
    for obs, view, action, spent, decision, budget in _play(planner, spec):
        assert view["action_mask"][action]
        if obs.rho.max() <= planner.rho_danger:
            assert spent == 0  # out of danger: the policy's own choice, no search
            continue
        in_danger += 1
        assert INTENTS[action] != "redispatch"  # priced inf: never grounded, never chosen
        per_intent = budget + 1  # a batched line screen adds its do-nothing base
        if stop_below is not None:  # a grounding predicted below 5 stops the search at once
            assert spent <= per_intent + 1
        else:
            assert 0 < spent <= 3 * per_intent + 1
        if action == 0:  # do nothing's prediction, made by the planner, reaches the shield
            assert decision.verdict.simulations == 0
            assert decision.verdict.proposal_rho != NOT_PREDICTED
    assert in_danger > 0


def test_simulate_accepts_do_nothing_without_a_power_flow(tmp_path):
    spec = resolve_controller("donothing+simulate")
    planner = spec.make_planner()
    decisions = [d for *_, d, _budget in _play(planner, spec, steps=6)]
    assert decisions and all(d.verdict.simulations == 0 and not d.verdict.vetoed
                             and d.verdict.proposal_rho == NOT_PREDICTED for d in decisions)


def _fake_context(rho, grounded_rho, asked, noop_rho=0.92, zone=0, flows=2):
    """A planner context at max ρ ``rho`` whose groundings predict ``grounded_rho`` for
    ``flows`` power flows each, and do nothing ``noop_rho``; ``asked`` collects the intents
    grounded."""
    from types import SimpleNamespace

    import numpy as np

    from hierzoo.actions.intents import Proposal
    from hierzoo.predict.simulation import Prediction

    def ground(intent):
        asked.append(intent)
        return Proposal(object(), intent, 3, Prediction(grounded_rho, True), simulations=flows)

    loads = np.full(zone + 2, 0.3)
    loads[zone + 1] = rho  # the zone's hottest line
    return SimpleNamespace(observation=SimpleNamespace(rho=loads), ground=ground,
                           predict_do_nothing=lambda: (Prediction(noop_rho, True), 1),
                           zone_lines=np.arange(zone, zone + 2))


def _view_and_choice(planner, action_mask):
    """A planner view with this mask (all-zero rows) and the policy's own choice on it."""
    import numpy as np

    view = {"observation": np.zeros((len(INTENTS), 22), np.float32),
            "action_mask": np.array(action_mask, np.int8)}
    rows, mask = torch.as_tensor(view["observation"])[None], torch.as_tensor(view["action_mask"] > 0)[None]
    return view, int(planner.net(rows, mask)[0].argmax())


@pytest.mark.parametrize("predicted, reconnects", [(0.9, True), (1.2, False)])
def test_out_of_danger_a_line_is_switched_back_when_predicted_below_the_limit(
        tmp_path, predicted, reconnects):
    path = _checkpoint(tmp_path / "p.pt", search={"reconnect_below": 1.0})
    planner = load_planner(path)
    asked = []
    view, policy_choice = _view_and_choice(planner, [1, 0, 1, 0, 0, 0])
    action = planner.act(view, _fake_context(0.7, predicted, asked, flows=4))
    assert asked == ["reconnect_line"] and planner.simulations == 4
    assert action == (INTENTS.index("reconnect_line") if reconnects else policy_choice)


@pytest.mark.parametrize("grounded_rho, acts", [(0.80, True), (0.93, False)])
def test_the_watch_band_tries_once_per_visit_and_acts_only_on_a_gain(tmp_path, grounded_rho, acts):
    path = _checkpoint(tmp_path / "p.pt", search={"watch_above": 0.9, "watch_reset": 0.05})
    planner = load_planner(path)
    view, policy_choice = _view_and_choice(planner, [1, 1, 0, 1, 0, 0])
    # max ρ along the visit: enter the band, linger, rise into danger (the full search),
    # come back, fall to 0.85 (the visit ends at watch_above - watch_reset), enter again
    tries = []
    for rho in (0.5, 0.92, 0.93, 0.96, 0.93, 0.86, 0.85, 0.91):
        asked = []
        action = planner.act(view, _fake_context(rho, grounded_rho, asked))
        tries.append(len(asked))
        assert "do_nothing" not in asked
        if rho <= 0.95 and asked:  # the preventive try: the policy's first acting intent
            assert len(asked) == 1
            assert action == (INTENTS.index(asked[0]) if acts else policy_choice)
        elif rho <= 0.95:
            assert action == policy_choice
    assert tries == [0, 1, 0, 2, 0, 0, 0, 1]  # danger grounds both legal acting intents
    asked = []
    planner.act(view, _fake_context(0.92, grounded_rho, asked, zone=5))
    assert len(asked) == 1  # another zone's planner (the same object) has a visit of its own
    asked = []
    planner.reset(0)  # the last step opened a visit; a new episode starts afresh
    planner.act(view, _fake_context(0.92, grounded_rho, asked))
    assert len(asked) == 1


def test_the_optimised_key_plays_optims_move_when_it_relieves_most(tmp_path):
    """stress case 4 (max ρ 1.26 at the first step) with only redispatch legal: the guided
    planner's own redispatch grounding, priced 0.05 as the shipped key prices it, loses to
    optim's sized move, which it plays as the redispatch intent; without the key it does
    nothing (its own move, so priced, gains too little)."""
    import numpy as np

    from hierzoo.planners.optim import OptimPlanner

    scen = get_scenario("stress")
    redispatch = INTENTS.index("redispatch")
    played = {}
    for key in (False, True):
        path = _checkpoint(tmp_path / f"p{key}.pt", search={"optimised": key,
                                                         "penalties": {"redispatch": 0.05}})
        spec = resolve_controller("hier+safer", path)
        env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 5}, **spec.env_kwargs())
        env.reset(seed=0, options=scen.reset_options(scen.episodes[4], 5))
        view = dict(env.observe("planner_0"))
        view["action_mask"] = np.isin(np.arange(len(INTENTS)), [0, redispatch]).astype(np.int8)
        planner, context = spec.make_planner(), env.planner_context("planner_0")
        choice = planner.act(view, context)
        played[key] = (choice, context.ground("redispatch"), planner.simulations)
        if key:  # what optim alone offers at the same state
            optim = OptimPlanner()
            assert optim.relieve(env.grid_observation, context, view["action_mask"]) == redispatch
            offered = context.ground("redispatch")
        env.close()
    (plain, own, plain_flows), (choice, move, flows) = played[False], played[True]
    assert plain == 0 and choice == redispatch and move.action == offered.action != own.action
    assert move.prediction.max_rho + 0.01 < own.prediction.max_rho + 0.05  # the penalty priced
    assert flows == plain_flows + 2  # optim's base and its check
