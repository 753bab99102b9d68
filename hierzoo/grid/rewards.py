"""The reward hierzoo grids use: L2RPN's line-margin reward, without the gift for open lines.

grid2op's ``L2RPNReward`` sums 1 − min(ρ, 1)² over lines, and an open line carries no flow,
so it scores a full 1: disconnecting lines raises that reward, which teaches a planner to
switch lines off. :class:`MarginReward` is the same sum over *connected* lines only (an open
line scores 0), on the same scale (at most the number of lines; 0 at a game over), so
returns stay comparable with L2RPN-style numbers while never paying for an outage.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from grid2op.Reward import BaseReward


class MarginReward(BaseReward):
    """Σ over connected lines of 1 − min(ρ, 1)², ρ from the backend's flows and limits."""

    def initialize(self, env: Any) -> None:
        self.reward_min = np.float32(0.0)
        self.reward_max = np.float32(env.backend.n_line)

    def __call__(self, action: Any, env: Any, has_error: bool, is_done: bool, is_illegal: bool,
                 is_ambiguous: bool) -> float:
        if is_done or has_error:
            return self.reward_min
        flow = np.abs(env.backend.get_line_flow())
        limit = np.abs(env.get_thermal_limit()) + 0.1  # as L2RPNReward, for stability
        margin = 1.0 - np.minimum(flow / limit, 1.0) ** 2
        status = np.asarray(env.backend.get_line_status(), dtype=np.float32)
        return np.float32(np.sum(margin * status))


def zone_margin(obs: Any, lines: np.ndarray, game_over: bool) -> float:
    """:class:`MarginReward` over ``lines`` only (a zone's), from an observation's ρ and line
    status: what a zonal planner can learn from beside the team's reward (0 at a game over)."""
    if game_over:
        return 0.0
    margin = 1.0 - np.minimum(obs.rho[lines], 1.0) ** 2
    return float(np.sum(margin * obs.line_status[lines]))
