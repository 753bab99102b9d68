"""Splitting a grid into connected zones, one per planner (the paper's multi-agent future work).

Zones are graph Voronoi cells of the substation graph: seeds are spread by farthest-point
sampling (the first is substation 0, each next one the substation farthest, in line hops,
from the seeds so far; ties to the lowest index), then every substation joins its nearest
seed (ties to the lower zone). Cells of a connected graph's Voronoi partition are connected,
so every planner operates a contiguous area, as regional operators do.
"""

from __future__ import annotations

from collections import deque

import numpy as np


def _hops(adjacency: list[list[int]], sources: list[int]) -> np.ndarray:
    """Line hops from the nearest of ``sources`` to every substation (BFS)."""
    dist = np.full(len(adjacency), np.iinfo(np.int64).max, dtype=np.int64)
    queue = deque(sources)
    for s in sources:
        dist[s] = 0
    while queue:
        u = queue.popleft()
        for v in adjacency[u]:
            if dist[v] > dist[u] + 1:
                dist[v] = dist[u] + 1
                queue.append(v)
    return dist


def split_zones(n_sub: int, line_or: np.ndarray, line_ex: np.ndarray, n_zones: int) -> np.ndarray:
    """Zone index (0 … n_zones-1) of every substation."""
    if not 1 <= n_zones <= n_sub:
        raise ValueError(f"cannot split {n_sub} substations into {n_zones} zones")
    adjacency: list[list[int]] = [[] for _ in range(n_sub)]
    for a, b in zip(line_or.tolist(), line_ex.tolist(), strict=True):
        if a != b:
            adjacency[a].append(b)
            adjacency[b].append(a)
    seeds = [0]
    while len(seeds) < n_zones:
        dist = _hops(adjacency, seeds)
        dist[seeds] = -1
        seeds.append(int(np.argmax(dist)))
    per_seed = np.stack([_hops(adjacency, [s]) for s in seeds])
    return np.argmin(per_seed, axis=0).astype(int)  # argmin takes the first zone on ties
