"""What can be done on one concrete grid: lines, bounded substation topologies, generators.

Enumerating every unitary topology is fine on case14 (178) and hopeless on larger grids
(66,810 on icaps, 65,505 at one 17-element substation alone), so the catalogue keeps at
most ``topologies_per_sub`` splits per substation, from substations with at most
``max_sub_elements`` elements, chosen deterministically (fewest elements moved first).
Catalogues are cached per grid and bounds, since tests and workers build many envs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from grid2op.Environment import BaseEnv


@dataclass(frozen=True)
class Topology:
    """One bus split of one substation: the target bus of each of its elements."""

    sub: int
    buses: tuple[int, ...]
    """Target bus (1 or 2) per element of the substation, in grid2op's sub order."""

    @property
    def moved(self) -> int:
        """How many elements leave bus 1."""
        return sum(b == 2 for b in self.buses)


@dataclass(frozen=True)
class Catalog:
    """The bounded, grid-specific candidate sets that intents are grounded on."""

    grid: str
    n_line: int
    n_sub: int
    topologies: tuple[Topology, ...]
    redispatchable: tuple[int, ...]
    """Generators that accept redispatching."""



def _sub_topologies(env: BaseEnv, sub: int, keep: int) -> list[Topology]:
    acts = env.action_space.get_all_unitary_topologies_set(env.action_space, sub_id=sub)
    start = int(np.sum(env.sub_info[:sub]))
    width = int(env.sub_info[sub])
    buses = {tuple(int(b) for b in a.set_bus[start : start + width]) for a in acts}
    splits = [Topology(sub, b) for b in buses if 2 in b]
    splits.sort(key=lambda t: (t.moved, t.buses))
    return splits[:keep]


_CACHE: dict[tuple[str, int, int], Catalog] = {}


def build_catalog(env: BaseEnv, topologies_per_sub: int = 8, max_sub_elements: int = 10) -> Catalog:
    """The catalogue of ``env``'s grid (cached per grid name and bounds)."""
    if topologies_per_sub < 0 or max_sub_elements < 0:
        raise ValueError("topologies_per_sub and max_sub_elements must be >= 0")
    key = (env.env_name, topologies_per_sub, max_sub_elements)
    if key not in _CACHE:
        _CACHE[key] = _build(env, topologies_per_sub, max_sub_elements)
    return _CACHE[key]


def _build(env: BaseEnv, topologies_per_sub: int, max_sub_elements: int) -> Catalog:
    topologies: list[Topology] = []
    for sub in range(env.n_sub):
        if 3 < env.sub_info[sub] <= max_sub_elements:
            topologies.extend(_sub_topologies(env, sub, topologies_per_sub))
    return Catalog(
        grid=env.env_name,
        n_line=int(env.n_line),
        n_sub=int(env.n_sub),
        topologies=tuple(topologies),
        redispatchable=tuple(int(g) for g in np.flatnonzero(env.gen_redispatchable)),
    )
