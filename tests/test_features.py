"""Feature rows are what the shipped policies were trained on: fast paths must not move them."""

from __future__ import annotations

import numpy as np
from conftest import CASE14

from hierzoo.actions import features as F
from hierzoo.grid.grids import make_grid_env


def test_line_row_is_the_row_of_line_features_on_every_line():
    env = make_grid_env(CASE14, seed=3)
    obs = env.reset()
    space = env.action_space
    checked = ties = 0
    for step in range(40):
        # ties in rho (open lines at 0) and a cooldown exercise the rank and timers
        action = space({"set_line_status": [(step % obs.n_line, -1)]}) if step % 7 == 0 else space({})
        obs, _, done, _ = env.step(action)
        if done:
            obs = env.reset()
        table = F.line_features(obs)
        ties += obs.n_line - np.unique(obs.rho).size
        for line in range(obs.n_line):
            np.testing.assert_array_equal(F.line_row(obs, line), table[line])
            checked += 1
    assert checked == 40 * 20
    assert ties > 0  # open lines (rho 0) tie: the rank's tie-break was exercised
