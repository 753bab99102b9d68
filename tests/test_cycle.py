"""One decision cycle: grid2op's Runner (HierzooAgent) and the AEC env execute the same
action at every step, for every shield, and a broken shield fails safe."""

from __future__ import annotations

import time

import numpy as np
import pytest
from grid2op.Agent import BaseAgent
from grid2op.Parameters import Parameters
from grid2op.Runner import Runner

import hierzoo
from hierzoo.controllers import resolve_controller
from hierzoo.cycle import DecisionCycle, ShieldFailure, combine
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import episode_seed, get_scenario
from hierzoo.grid.grids import make_grid_env
from hierzoo.grid2op_agent import HierzooAgent
from hierzoo.planners.scripted import RandomPlanner
from hierzoo.shields import SHIELDS, Shield, Verdict, is_do_nothing

EPISODES, STEPS = [0], 30


class RedispatchInstead(Shield):
    """Vetoes every move and executes a redispatch instead: a veto that is not do nothing."""

    name = "redispatch_instead"

    def check(self, obs, proposal):
        if is_do_nothing(proposal.action):
            return Verdict(proposal.action, False)
        moves = self.grounder.redispatch_moves(obs)
        if not moves:
            return Verdict(self.fallback(), True)
        gen, amount = moves[0]
        return Verdict(self.grounder.redispatch_action(gen, amount / 2), True, False)


def _shield(name: str) -> Shield:
    return RedispatchInstead() if name == RedispatchInstead.name else SHIELDS[name]()


def _recording(act, out: list):
    """``act`` that records the action it returns (as grid2op serialises it)."""
    def wrapped(*args, **kwargs):
        action = act(*args, **kwargs)
        out.append(action.as_serializable_dict())
        return action
    return wrapped


class ShieldPerEpisode(BaseAgent):
    """One HierzooAgent per shield, each for ``len(EPISODES)`` consecutive episodes: grid2op's
    Runner seeds its agent once before each episode (``agent_seeds``), and the env it builds
    costs more than every shield's episodes together, so one Runner plays them all. (The
    Runner plays a shallow copy of its agent: the episode count lives in a shared list.)"""

    def __init__(self, env, shields: list[str]):
        super().__init__(env.action_space)
        self.agents = [HierzooAgent(env, "random", shield=_shield(s)) for s in shields]
        self.actions: list[list[dict]] = [[] for _ in shields]
        self.seeded: list[int] = []

    def seed(self, seed):
        self.seeded.append(seed)
        return self.agents[self._shield].seed(seed)

    @property
    def _shield(self) -> int:
        return (len(self.seeded) - 1) // len(EPISODES)

    def act(self, observation, reward, done=False):
        action = self.agents[self._shield].act(observation, reward, done)
        self.actions[self._shield].append(action.as_serializable_dict())
        return action


@pytest.fixture(scope="module")
def runner_actions() -> dict[str, list[dict]]:
    """What grid2op's Runner hands to ``env.step`` for each shield of :data:`CYCLE_SHIELDS`."""
    scen = get_scenario("nominal")
    env = make_grid_env(scen.grid)
    agent = ShieldPerEpisode(env, CYCLE_SHIELDS)
    eps = [scen.episodes[i] for i in EPISODES] * len(CYCLE_SHIELDS)
    opts = [{k: v for k, v in scen.reset_options(ep, STEPS).items()
             if k not in ("time serie id", "max step")} for ep in eps]
    seeds = [episode_seed(0, i) for i in EPISODES] * len(CYCLE_SHIELDS)
    Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent).run(
        len(eps), episode_id=[ep.chronic_index for ep in eps], max_iter=STEPS,
        env_seeds=seeds, agent_seeds=seeds, reset_options=opts)
    env.close()
    assert agent.seeded == seeds  # one seed per episode: each shield played its own
    return dict(zip(CYCLE_SHIELDS, agent.actions, strict=True))


def _aec_actions(shield: str | None, controller: str = "random") -> tuple[list[dict], int]:
    scen = get_scenario("nominal")
    spec = resolve_controller(controller)
    options = spec.env_kwargs() | ({} if shield is None else {"shield": _shield(shield)})
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": STEPS} | options)
    actions: list[dict] = []
    env.cycle.executable = _recording(env.cycle.executable, actions)  # what raw_env steps
    planner, vetoes = spec.make_planner(), 0
    for i in EPISODES:
        record = run_episode(env, planner, scen, scen.episodes[i], episode_seed(0, i), spec.name,
                             STEPS)
        vetoes += record["vetoes"]
    env.close()
    return actions, vetoes


CYCLE_SHIELDS = [*SHIELDS, RedispatchInstead.name]


@pytest.mark.slow
@pytest.mark.parametrize("shield", CYCLE_SHIELDS)
def test_runner_and_aec_execute_the_same_action_at_every_step(shield, runner_actions):
    runner = runner_actions[shield]
    aec, vetoes = _aec_actions(shield)
    assert len(runner) == len(aec) >= len(EPISODES)  # both played the same steps...
    for step, (a, b) in enumerate(zip(runner, aec, strict=True)):
        assert a == b, f"step {step} differs"  # ...the same way
    if shield != "none":
        assert vetoes > 0  # the comparison covers vetoes, not only accepted proposals


def test_a_zonal_controller_plays_as_its_planners_through_the_runner():
    """``NAME@N`` through grid2op's agent interface runs N zonal planners, as the AEC env
    does (the agent once built a one-planner cycle and played another controller); idle
    zones off, so that calm zones act too."""
    scen, spec = get_scenario("nominal"), resolve_controller("random+simulate@2,noidle")
    env = make_grid_env(scen.grid)
    agent = HierzooAgent(env, spec)
    assert agent.cycle.planners == ["planner_0", "planner_1"]
    runner: list[dict] = []
    agent.act = _recording(agent.act, runner)
    ep = scen.episodes[EPISODES[0]]
    opts = {k: v for k, v in scen.reset_options(ep, STEPS).items()
            if k not in ("time serie id", "max step")}
    seed = episode_seed(0, EPISODES[0])
    Runner(**env.get_params_for_runner(), agentClass=None, agentInstance=agent).run(
        1, episode_id=[ep.chronic_index], max_iter=STEPS, env_seeds=[seed],
        agent_seeds=[seed], reset_options=[opts])
    env.close()
    aec, _ = _aec_actions(None, "random+simulate@2,noidle")
    assert len(runner) == len(aec) > 10  # (random moves end the episode at step 24)
    assert runner == aec
    assert any(a != {} for a in aec)  # the planners acted: the comparison is not of no-ops


# ----- a shield that fails, fails safe -------------------------------------------------------
class Raises(Shield):
    name = "raises"

    def check(self, obs, proposal):
        raise RuntimeError("plug-in bug")


class NotAVerdict(Shield):
    name = "not_a_verdict"

    def check(self, obs, proposal):
        return "accept"


class Ambiguous(Shield):
    """Vetoes and executes an action that sets a line both on and off."""

    name = "ambiguous"

    def check(self, obs, proposal):
        action = self.grounder.space({"set_line_status": [(0, -1)], "change_line_status": [0]})
        return Verdict(action, True, True)


class InCooldown(Shield):
    """Vetoes and executes a switch of a line that is in cooldown."""

    name = "in_cooldown"

    def check(self, obs, proposal):
        line = int(np.argmax(obs.time_before_cooldown_line))
        if obs.time_before_cooldown_line[line] == 0:
            return Verdict(proposal.action, False)
        return Verdict(self.grounder.line_action(line, +1), True, True)


class Slow(Shield):
    name = "slow"

    def check(self, obs, proposal):
        time.sleep(0.05)
        return Verdict(proposal.action, False)


class TooMany(Shield):
    """Vetoes and executes splits of two substations at once (the rules allow one)."""

    name = "too_many"

    def check(self, obs, proposal):
        g = self.grounder
        subs = [t.sub for t in g.catalog.topologies]
        first = subs.index(subs[0])
        second = next(i for i, s in enumerate(subs) if s != subs[0])
        action = g.topology_action(obs, first) + g.topology_action(obs, second)
        return Verdict(action, True, True)


def _least_loaded_off(agent, view, context):
    """Switch off the least loaded line that may be (harmless, and then it is in cooldown)."""
    layout, mask = context.layout, view["action_mask"]
    for line in np.argsort(context.observation.rho, kind="stable"):
        if mask[layout.disconnect(line)]:
            return layout.disconnect(line)
    return 0


@pytest.mark.parametrize("broken", [Raises, NotAVerdict, Ambiguous, InCooldown, TooMany, Slow])
def test_a_broken_shield_executes_do_nothing_and_is_counted(broken):
    from hierzoo.cycle import play_cycle

    param = Parameters()
    param.NB_TIMESTEP_COOLDOWN_LINE = 3  # case14's own is 0: no line is ever in cooldown
    env = hierzoo.env(mode="flat", shield=broken(), max_steps=6, shield_deadline=0.01,
                      param=param)
    env.reset(seed=0)
    executed = []
    failures = 0
    with pytest.warns(RuntimeWarning, match=broken.name) as warned:
        for _ in range(6):
            info = play_cycle(env, _least_loaded_off,
                              lambda r, d: executed.append((d.failure, d.action)))
            failures += int(info["shield_failures"])
            if env.terminations["shield_0"] or env.truncations["shield_0"]:
                break
    failed = [action for failure, action in executed if failure]
    assert failed and failures == len(failed)  # every failure counted in the infos
    assert all(is_do_nothing(a) for a in failed)  # and do nothing executed
    assert len([w for w in warned if broken.name in str(w.message)]) == 1  # warned once


def test_strict_raises_instead():
    env = make_grid_env("l2rpn_case14_sandbox", seed=0)
    cycle = DecisionCycle(env, mode="flat", shield=NotAVerdict(), strict=True)
    obs = env.reset()
    with pytest.raises(ShieldFailure, match="not a Verdict"):
        cycle.decide(obs, {"planner_0": 1})
    cycle = DecisionCycle(env, mode="flat", shield=Raises(), strict=True)
    with pytest.raises(RuntimeError, match="plug-in bug"):
        cycle.decide(obs, {"planner_0": 1})
    env.close()


def test_agent_refuses_two_shields():
    env = make_grid_env("l2rpn_case14_sandbox")
    with pytest.raises(ValueError, match="already names shield"):
        HierzooAgent(env, "expert+projection", shield=Raises())
    env.close()


class Broken(RandomPlanner):
    """A planner that raises at its third call."""

    def reset(self, seed=None):
        super().reset(seed)
        self.calls = 0

    def act(self, observation, context=None):
        self.calls += 1
        if self.calls == 3:
            raise ZeroDivisionError("planner bug")
        return super().act(observation, context)


def test_a_planner_that_raises_fails_its_episode_not_the_run():
    scen = get_scenario("nominal")
    env = hierzoo.raw_env(**scen.env_kwargs() | {"max_steps": 10, "mode": "flat"})
    record = run_episode(env, Broken(), scen, scen.episodes[0], episode_seed(0, 0), "broken", 10)
    assert record["failure_mode"] == "error" and not record["survived"]
    assert record["error"] == "ZeroDivisionError: planner bug" and record["steps"] == 2
    fine = run_episode(env, RandomPlanner(), scen, scen.episodes[1], episode_seed(0, 1), "ok", 10)
    assert fine["error"] == "" and fine["steps"] > 0  # the env plays on after the error
    env.close()


def test_the_coordinator_sends_the_best_subset_when_the_whole_is_worse():
    """Three zonal proposals whose merge is predicted worse than two of them together: the
    judged merge sends that pair (every prediction counted); a merge as good as its best part
    goes as it is, for one prediction."""
    from hierzoo.actions.intents import Proposal
    from hierzoo.cycle import DecisionCycle
    from hierzoo.predict.simulation import Prediction

    raw = hierzoo.raw_env(grid="l2rpn_case14_sandbox", planners=3, shield="none")
    raw.reset(seed=0)
    cycle, obs = DecisionCycle(raw.grid_env, planners=3, judge_merge=True), raw.grid_observation
    lines = [cycle.grounder.line_action(li, -1) for li in (3, 9, 16)]
    parts = [Proposal(a, "disconnect_line", li, Prediction(rho, True), simulations=1)
             for a, li, rho in zip(lines, (3, 9, 16), (0.90, 0.93, 0.97), strict=True)]
    loads = {frozenset([3, 9, 16]): 1.20, frozenset([3, 9]): 0.85, frozenset([3, 16]): 0.99,
             frozenset([9, 16]): 1.05}

    def predict(obs, action):
        out = frozenset(np.flatnonzero(action.get_topological_impact(obs.line_status)[0]).tolist())
        return Prediction(loads[out], True)

    cycle.grounder.predict = predict
    merged = combine(parts, lambda a: True)
    assert len(merged.parts) == 3 and merged.simulations == 3
    best = cycle.judged(obs, merged)
    assert {p.target for p in best.parts} == {3, 9} and best.prediction.max_rho == 0.85
    assert best.simulations == 3 + 1 + 3 and best.skipped == 1  # the whole, then 3 pairs
    loads[frozenset([3, 9, 16])] = 0.88  # the whole beats every part: it goes, one more flow
    kept = cycle.judged(obs, merged)
    assert len(kept.parts) == 3 and kept.simulations == 4 and kept.prediction.max_rho == 0.88
    raw.close()


def test_sequential_grounding_predicts_each_candidate_with_the_earlier_proposal():
    """``sequential``: the second planner's candidates skip what the first one's proposal
    touches, and each is predicted together with it; the least loaded whole wins, and its
    proposal holds the candidate alone (no prediction: its own effect was not predicted)."""
    from hierzoo.cycle import DecisionCycle
    from hierzoo.predict.simulation import Prediction

    raw = hierzoo.raw_env(grid="l2rpn_case14_sandbox", shield="none")
    raw.reset(seed=0)
    obs = raw.grid_observation
    cycle = DecisionCycle(raw.grid_env, planners=2, zones="shared", sequential=True, budget=4)
    g = cycle.grounders["planner_1"]
    first = g.line_action(int(np.argmax(obs.rho)), -1)
    seen = []

    def predict(obs, action):
        lines = np.flatnonzero(action.get_topological_impact(obs.line_status)[0]).tolist()
        seen.append(lines)
        return Prediction(1.0 - 0.01 * sum(lines), True)  # the highest other line is best

    g.predict = predict
    out = g.ground_after(obs, "disconnect_line", first, lambda a: True)
    first_line = int(np.argmax(obs.rho))
    assert len(seen) == 4 and all(first_line in lines and len(lines) == 2 for lines in seen)
    best = max(max(set(lines) - {first_line}) for lines in seen)
    assert out.kind == "disconnect_line" and out.target == best and out.prediction is None
    assert out.simulations == 4 and not np.any(first.get_topological_impact()[0]
                                               & out.action.get_topological_impact()[0])
    refused = g.ground_after(obs, "disconnect_line", first, lambda a: False)
    assert refused.kind == "do_nothing" and refused.simulations == 0
    raw.close()


def test_seq_is_refused_for_a_planner_of_concrete_actions():
    from hierzoo.controllers import UnknownControllerError, resolve_controller

    assert resolve_controller("hier+safer@areas,seq").zonal.coordination >= {"seq"}
    with pytest.raises(UnknownControllerError, match="drop ',seq'"):
        resolve_controller("expert@2,seq")
