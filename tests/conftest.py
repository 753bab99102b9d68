"""Shared fixtures: small, seeded environments and a loop that drives them."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import hierzoo
from hierzoo.planners import Planner

warnings.filterwarnings("ignore")

CASE14 = "l2rpn_case14_sandbox"
ICAPS = "l2rpn_icaps_2021"


def run_cycles(env, planner: Planner, cycles: int, on_cycle=None) -> int:
    """Drive ``env`` with ``planner`` and a mask-following shield until ``cycles`` are done
    or the episode ends; returns the cycles done.

    ``on_cycle(raw_env, proposal, verdict, shield_action)`` runs before each grid step.
    """
    done = 0
    for agent in env.agent_iter():
        obs, _r, term, trunc, _info = env.last()
        if term or trunc:  # the episode is over; dead agents are left for the caller
            break
        if agent == "shield_0":
            action = int(np.flatnonzero(obs["action_mask"])[0])
            raw = env.unwrapped
            if on_cycle is not None:  # before the grid steps: the observation is still live
                on_cycle(raw, raw.proposal, raw.shield_verdict, action)
            env.step(action)
            done += 1
            if done >= cycles:
                break
        else:
            env.step(planner.act(obs, env.unwrapped))
    return done


@pytest.fixture
def case14_env():
    e = hierzoo.env(grid=CASE14, max_steps=50)
    e.reset(seed=0)
    yield e
    e.close()
