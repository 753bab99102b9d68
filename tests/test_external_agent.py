"""Any grid2op agent in hierzoo's episodes: ``agent:MODULE:CLASS[+SHIELD]``."""

from __future__ import annotations

import numpy as np
import pytest
from grid2op.Agent import BaseAgent

import hierzoo
from hierzoo.controllers import UnknownControllerError, resolve_controller
from hierzoo.cycle import play_cycle
from hierzoo.evaluation.episodes import run_task
from hierzoo.evaluation.scenarios import episode_seed

HERE = "test_external_agent"  # this module, importable by name (tests/ is on the path)


class CutLineThree(BaseAgent):
    """Disconnects line 3 at every step (legal once; grid2op judges the rest)."""

    def act(self, observation, reward, done=False):
        return self.action_space({"set_line_status": [(3, -1)]})


class Boom(BaseAgent):
    def act(self, observation, reward, done=False):
        raise RuntimeError("the agent broke")


class NotAnAction(BaseAgent):
    def act(self, observation, reward, done=False):
        return {"set_line_status": [(3, -1)]}


def test_the_do_nothing_agent_plays_as_donothing_episode_for_episode():
    """grid2op's DoNothingAgent on stress: the same survival and steps as hierzoo's
    ``donothing`` (the first 3 episodes here; all 20 in the closing note of issue 41)."""
    agent, plain = resolve_controller("agent:grid2op.Agent:DoNothingAgent"), resolve_controller("donothing")
    for i in range(3):
        a, b = (run_task((spec, "stress", i, episode_seed(0, i), 200)) for spec in (agent, plain))
        assert (a["survived"], a["steps"], a["max_rho"]) == (b["survived"], b["steps"], b["max_rho"])
        assert a["failure_mode"] != "error", a["error"]


def test_the_agents_action_is_the_proposal_and_the_shield_judges_it():
    spec = resolve_controller(f"agent:{HERE}:CutLineThree")
    env = hierzoo.env(grid="l2rpn_case14_sandbox", **spec.env_kwargs())
    planner = spec.make_planner()
    env.reset(seed=0)
    planner.reset(0)
    raw = env.unwrapped
    seen = []
    play_cycle(env, planner, lambda raw, decision: seen.append(decision))
    status = seen[0].proposal.action.line_set_status
    assert status[3] == -1 and np.count_nonzero(status) == 1 and seen[0].code == 0
    assert not raw.grid_observation.line_status[3]  # grid2op executed it
    env.close()


@pytest.mark.parametrize("cls, message", [("Boom", "RuntimeError: the agent broke"),
                                          ("NotAnAction", "TypeError: a planner played a dict")])
def test_an_agent_that_fails_fails_its_episode_not_the_run(cls, message):
    rec = run_task((resolve_controller(f"agent:{HERE}:{cls}+safer"), "stress", 0, 0, 5))
    assert rec["failure_mode"] == "error" and rec["error"].startswith(message)


@pytest.mark.parametrize("name, words", [
    ("agent:nowhere_at_all:X", "cannot import 'nowhere_at_all'"),
    ("agent:grid2op.Agent:NoSuchAgent", "has no class or function 'NoSuchAgent'"),
    ("agent:DoNothingAgent", "spell it agent:MODULE:CLASS"),
    ("agent:grid2op.Agent:DoNothingAgent@2", "drop the '@...'"),
    ("agent:grid2op.Agent:DoNothingAgent+nope", "no shield 'nope'"),
])
def test_a_bad_agent_name_is_one_line(name, words):
    with pytest.raises(UnknownControllerError) as err:
        resolve_controller(name)
    assert words in str(err.value) and "\n" not in str(err.value)
