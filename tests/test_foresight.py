"""The foresight teacher: exact copies of the real future, a hook only teachers get, it acts."""

from __future__ import annotations

import numpy as np
import pytest

import hierzoo
from hierzoo.agents.controllers import LEARNED, SCRIPTED, resolve_controller
from hierzoo.agents.foresight import ForesightPlanner
from hierzoo.agents.foresight_labels import IntentForesight
from hierzoo.agents.guided import GuidedPlanner
from hierzoo.agents.planners import DoNothingPlanner, Planner, PlannerContext
from hierzoo.agents.policy import PolicyPlanner
from hierzoo.agents.privileged import bind_privileged, is_privileged
from hierzoo.agents.teacher import teacher_target
from hierzoo.cycle import play_cycle
from hierzoo.evaluation.episodes import run_episode
from hierzoo.evaluation.scenarios import get_scenario
from hierzoo.predict import grid2op_private
from tests.conftest import without_wall

WIDE = get_scenario("stress_wide")
#: stress_wide episode 18, 0000@204/L15: do nothing ends in a game over at step 15, the
#: expert at step 22.
SAVED = 18


def _env(steps: int, index: int, seed: int = 0, mode: str = "flat") -> hierzoo.raw_env:
    env = hierzoo.raw_env(**WIDE.env_kwargs() | {"max_steps": steps}, mode=mode, shield="none")
    grid2op_private.canonical_opponent(env.grid_env, seed, steps)
    env.reset(seed=seed, options=WIDE.reset_options(WIDE.episodes[index], steps))
    return env


def test_a_copy_replays_the_real_future_exactly_with_the_outage_locked():
    env = _env(200, 3)  # 0000@9/L1+L12: a double outage, locked by the opponent
    real = env.grid_env
    locked = list(WIDE.episodes[3].outage_lines)
    copy = real.copy()
    assert grid2op_private.opponent(copy).get_state() == grid2op_private.opponent(real).get_state()
    noop = real.action_space({})
    for _ in range(12):
        a, _, done_a, _ = real.step(noop)
        b, _, done_b, _ = copy.step(noop)
        assert done_a == done_b is False
        assert np.array_equal(a.rho, b.rho) and np.array_equal(a.line_status, b.line_status)
        assert not b.line_status[locked].any()
    again = real.copy()
    _, _, _, info = again.step(real.action_space({"set_line_status": [(locked[0], 1)]}))
    assert info["is_illegal"] and not again.current_obs.line_status[locked[0]]
    for e in (copy, again):
        e.close()


class _Snooper(Planner):
    """An ordinary planner that would like the env: it has the method, not the flag."""

    bound = False

    def bind_future(self, port):  # pragma: no cover - must never be called
        self.bound = True

    def act(self, observation, context=None):
        return 0


def test_only_a_planner_that_declares_itself_privileged_gets_the_future():
    env = _env(3, 0)
    snooper = _Snooper()
    snooper.privileged = True  # an instance cannot promote itself: the class decides
    bind_privileged(snooper, env)
    assert not snooper.bound
    # nothing a planner is given otherwise holds the env
    assert "env" not in " ".join(PlannerContext.__slots__)
    privileged = [n for n, make in SCRIPTED.items() if is_privileged(make)]
    assert privileged == ["foresight", "foresight_intents"]
    for cls in (DoNothingPlanner, PolicyPlanner, GuidedPlanner):
        assert not is_privileged(cls)
    assert set(LEARNED) == {"flat", "hier", "guided"}  # learned ones load PolicyPlanner/Guided
    with pytest.raises(RuntimeError, match="real future"):
        ForesightPlanner().act(env.observe("planner_0"), env.planner_context("planner_0"))


def _play(planner: Planner, steps: int, index: int) -> dict:
    env = _env(steps, index)
    spec = resolve_controller("foresight")
    return run_episode(env, planner, WIDE, WIDE.episodes[index], 0, spec.name, steps)


def test_foresight_acts_before_the_game_over_and_replays_the_same_record():
    steps = 24
    lost = _play(DoNothingPlanner(), steps, SAVED)
    assert lost["failure_mode"] != "time_limit" and lost["steps"] < 20
    teacher = ForesightPlanner(width=4, max_rollouts=8)
    first = _play(teacher, steps, SAVED)
    assert first["survived"] and first["steps"] == steps
    assert teacher.searches >= 1 and teacher.divergences == 0
    # every power flow counted: at least one copy step per real step, plus the search's
    assert first["simulations"] >= steps + teacher.rollouts
    second = _play(ForesightPlanner(width=4, max_rollouts=8), steps, SAVED)
    assert without_wall(first) == without_wall(second)


def test_the_optimised_candidate_is_a_dispatch_sized_at_the_state_it_meets():
    env = _env(24, SAVED)
    teacher = ForesightPlanner(optimised=True)
    bind_privileged(teacher, env)
    noop = env.grid_env.action_space({})
    for _ in range(12):  # do nothing until the load peak nears a line's limit
        env.grid_env.step(noop)
    obs = env.grid_env.current_obs
    assert obs.rho.max() > 0.95
    move, noop_rho = teacher.optimised_move(obs, noop)
    assert move is not None and noop_rho > 0.95 and np.abs(move.redispatch).sum() > 0
    assert teacher.simulations == 1  # the base it is sized at: one simulate


def test_intent_labels_put_their_mass_on_the_intents_whose_futures_survive():
    """The labeller of a student of intents: on episode 18 the expert's own continuation dies
    within the horizon, so intents are scored by rollouts before the game over; a soft target
    weighs only the intents that survive, and the real grid is never touched by the search."""
    env = _env(20, SAVED, mode="hierarchical")
    teacher = IntentForesight(horizon=6)
    teacher.reset()
    bind_privileged(teacher, env)
    scored = 0
    for _ in range(20):
        mask = env.observe("planner_0")["action_mask"].astype(bool)
        before = env.grid_observation.rho.copy()
        label, target, own = teacher_target(teacher, env, mask, 0.05)
        assert np.array_equal(before, env.grid_observation.rho)  # copies only
        assert mask[own] and target.sum() == pytest.approx(1.0) and not target[~mask].any()
        scores = teacher.last_scores
        if len(scores) > 1:
            scored += 1
            survivors = teacher.last_survivors
            if survivors:
                assert target[survivors].sum() > 1 - 1e-6
        play_cycle(env, {"planner_0": own})
        if env.terminations["planner_0"] or env.truncations["planner_0"]:
            break
    assert scored >= 1 and teacher.labelled == scored
    assert env.grid_env.current_obs.current_step == 20  # it plays its labels and survives
    assert teacher.divergences == 0  # following its own labels, the plan is never rebuilt


def test_replan_rebuilds_the_plan_every_step_and_still_saves_the_episode():
    """``replan``: a fresh plan from the real state each step (a copy a step at least, where
    the kept plan needs fewer), so a searched sequence is played one move at a time; on
    SAVED it still searches and survives the 24 steps."""
    steps = 24
    kept = ForesightPlanner(width=4, max_rollouts=8)
    _play(kept, steps, SAVED)
    replanned = ForesightPlanner(width=4, max_rollouts=8, replan=True)
    record = _play(replanned, steps, SAVED)
    assert record["survived"] and replanned.searches >= 1
    assert replanned.copies >= steps > kept.copies - kept.rollouts


def test_the_probe_prints_each_searched_move_in_words(capsys):
    """``eval/foresight_probe.py --moves``: one line per search (stress_wide 40 searches at
    step 0, max ρ 1.45), and moves described by what they split, redispatch and switch."""
    from tests.conftest import load_script

    probe = load_script("eval/foresight_probe.py")
    assert probe.main(["--episodes", "40", "--max-steps", "14", "--option", "replan=True",
                       "--option", "width=2", "--option", "max_rollouts=2", "--moves"]) == 0
    out = capsys.readouterr().out
    assert "  step 0, max rho 1.453: " in out
    env = _env(2, SAVED)
    space = env.grid_env.action_space
    env.close()
    assert probe.describe(space({})) == "do nothing"
    assert probe.describe(space({"set_line_status": [(7, -1)]})) == "line 7 switched"
    assert probe.describe(space({"redispatch": [(1, 10.0)]})) == "gen 1 +10 MW"
    assert probe.option("optimised=true") == ("optimised", True)  # any case: a bool
    assert probe.option("optimised=False") == ("optimised", False)
    assert probe.option("first_step=forecast") == ("first_step", "forecast")
    with pytest.raises(ValueError, match="optimised must be True or False"):
        ForesightPlanner(optimised="yes")
