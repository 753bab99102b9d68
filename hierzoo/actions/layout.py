"""The flat action layout: which index of a flat planner's ``Discrete(A)`` means what.

    0                          do nothing
    1 ... n_line               switch line i off          (disconnect(i) = 1 + i)
    1 + n_line ... 2 n_line    switch line i back on       (reconnect(i) = 1 + n_line + i)
    1 + 2 n_line ...           catalogued split t          (topology(t) = 1 + 2 n_line + t)

The arithmetic lives here once: the grounding, the scripted planners and the tests ask
this object instead of computing offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FlatLayout:
    """Index arithmetic of the flat action set of one grid."""

    n_line: int
    n_topologies: int

    @property
    def size(self) -> int:
        return 1 + 2 * self.n_line + self.n_topologies

    def disconnect(self, line: int) -> int:
        return 1 + int(line)

    def reconnect(self, line: int) -> int:
        return 1 + self.n_line + int(line)

    def topology(self, index: int) -> int:
        return 1 + 2 * self.n_line + int(index)

    def disconnections(self, mask: np.ndarray) -> np.ndarray:
        """The part of a flat mask (or row array) that switches lines off, by line."""
        return mask[1 : 1 + self.n_line]

    def reconnections(self, mask: np.ndarray) -> np.ndarray:
        """The part of a flat mask (or row array) that switches lines on, by line."""
        return mask[1 + self.n_line : 1 + 2 * self.n_line]

    def topologies(self, mask: np.ndarray) -> np.ndarray:
        """The part of a flat mask (or row array) of catalogued splits, by split."""
        return mask[1 + 2 * self.n_line :]

    def decode(self, index: int) -> tuple[str, int]:
        """(kind, line or split index) of a flat index; a bad index is a ValueError."""
        index = int(index)
        if not 0 <= index < self.size:
            raise ValueError(f"flat action {index} is outside [0, {self.size})")
        if index == 0:
            return "do_nothing", -1
        if index <= self.n_line:
            return "disconnect_line", index - 1
        if index <= 2 * self.n_line:
            return "reconnect_line", index - 1 - self.n_line
        return "topology", index - 1 - 2 * self.n_line
