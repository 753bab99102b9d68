"""Chronics held in memory, so that starting an episode reads no file.

grid2op's ``Multifolder`` reads a chronic's CSV files again at every reset (14 ms of a
case14 reset, 23 ms on icaps); the grids bundled with grid2op hold two or three chronics of
a few hundred steps, so keeping them all in a ``MultifolderWithCache`` costs a few MB. A
reset at ``"init ts"`` then also skips rows by moving an index (:func:`skip_rows`) instead
of building and dropping every skipped step. The episodes are the same (tested).
"""

from __future__ import annotations

import types

from grid2op.Chronics import GridStateFromFile, MultifolderWithCache
from grid2op.Environment import BaseEnv


def cache_chronics(env: BaseEnv) -> bool:
    """Load every chronic of ``env`` in memory (if it uses ``MultifolderWithCache``).

    Call it before seeding ``env``: grid2op drops the chronics' seeds when the cache is
    rebuilt. Returns whether the cache was set up.
    """
    data = env.chronics_handler.real_data
    if not isinstance(data, MultifolderWithCache):
        return False
    data.set_filter(lambda _path: True)
    env.chronics_handler.reset()
    for chronic in data._cached_data:  # grid2op has no public accessor for the cache
        if isinstance(chronic, GridStateFromFile) and chronic.chunk_size is None:
            chronic.fast_forward = types.MethodType(skip_rows, chronic)
    return True


def skip_rows(self: GridStateFromFile, nb_timestep: int) -> None:
    """``GridStateFromFile.fast_forward`` for data held in memory, without the loop.

    grid2op starts an episode at "init ts" by calling ``load_next`` once per skipped step
    and dropping what it builds (~2 ms of a case14 reset at a random start). Moving the
    row index, step counter and date at once gives the same state; where the loop would
    stop (the chronic's or max_iter's end), the loop runs and raises as before.
    """
    last = self.current_index + nb_timestep
    if last >= self.tmp_max_index or (self._max_iter > 0
                                      and self.curr_iter + nb_timestep - 1 > self._max_iter):
        return GridStateFromFile.fast_forward(self, nb_timestep)
    self.current_index = last
    self.curr_iter += nb_timestep
    self.current_datetime += nb_timestep * self.time_interval
    return None
