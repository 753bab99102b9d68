"""Splitting a grid into connected zones, one per planner (the paper's multi-agent future work).

Three sources: the grid's own areas, where its rules define them (``RulesByArea`` on
``l2rpn_idf_2023``: each area its own per-step limits, :func:`hierzoo._grid2op.rule_areas`);
a user's partition as data (:func:`read_partition`: a JSON file substation → zone, checked:
every substation once, zones connected unless the file says otherwise); or, for any grid,
:func:`split_zones` below.

Zones are graph Voronoi cells of the substation graph: seeds are spread by farthest-point
sampling (the first is substation 0, each next one the substation farthest, in line hops,
from the seeds so far; ties to the lowest index), then every substation joins its nearest
seed (ties to the lower zone). Cells of a connected graph's Voronoi partition are connected,
so every planner operates a contiguous area, as regional operators do.
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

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


class ZoneError(ValueError):
    """A zones option or partition file that cannot split this grid (one line, with the way out)."""


def _components(members: np.ndarray, adjacency: list[list[int]]) -> int:
    """How many connected pieces the substations ``members`` form (lines inside them only)."""
    todo, pieces = set(members.tolist()), 0
    while todo:
        pieces += 1
        queue = deque([todo.pop()])
        while queue:
            for v in adjacency[queue.popleft()]:
                if v in todo:
                    todo.discard(v)
                    queue.append(v)
    return pieces


def checked_partition(zone_of: np.ndarray, line_or: np.ndarray, line_ex: np.ndarray,
                      connected: bool = True, where: str = "zones") -> np.ndarray:
    """``zone_of`` (a zone index 0 … k-1 for every substation, each zone used) as an array,
    a :class:`ZoneError` when a zone is split into pieces and ``connected`` asks otherwise."""
    zone_of = np.asarray(zone_of, dtype=int)
    adjacency: list[list[int]] = [[] for _ in range(len(zone_of))]
    for a, b in zip(line_or.tolist(), line_ex.tolist(), strict=True):
        adjacency[a].append(b)
        adjacency[b].append(a)
    for z in range(int(zone_of.max()) + 1):
        members = np.flatnonzero(zone_of == z)
        if connected and (pieces := _components(members, adjacency)) > 1:
            raise ZoneError(f"{where}: zone {z} ({len(members)} substations) is {pieces} "
                            "unconnected pieces: join them, or say \"connected\": false")
    return zone_of


def read_partition(path: str | Path, sub_names: list[str], line_or: np.ndarray,
                   line_ex: np.ndarray) -> np.ndarray:
    """The zone of every substation from a JSON file: an object mapping each substation (its
    index or its name) to a zone label, either at the top level or under ``"zones"`` beside
    ``"connected": false`` when a zone may be in pieces. Zones are numbered in the order of
    their first substation. A :class:`ZoneError` names what is wrong and the way out."""
    where = f"zones file {path}"
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ZoneError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ZoneError(f"{where}: not JSON ({exc}): give an object substation -> zone") from None
    connected = True
    if isinstance(doc, dict) and isinstance(doc.get("zones"), dict):
        connected = doc.get("connected", True)
        if not isinstance(connected, bool):
            raise ZoneError(f"{where}: \"connected\" must be true or false, got {connected!r}")
        doc = doc["zones"]
    if not isinstance(doc, dict) or not doc:
        raise ZoneError(f"{where}: expected an object mapping each substation (index or name) "
                        "to a zone, e.g. {\"0\": \"north\", \"1\": \"south\", ...}")
    index = {name: i for i, name in enumerate(sub_names)} | {str(i): i for i in range(len(sub_names))}
    labels: dict[int, Any] = {}
    for key, label in doc.items():
        if key not in index:
            raise ZoneError(f"{where}: {key!r} names no substation of this grid (indices "
                            f"0..{len(sub_names) - 1} or names such as {sub_names[0]!r})")
        if not isinstance(label, (str, int)) or isinstance(label, bool):
            raise ZoneError(f"{where}: substation {key!r}'s zone must be a name or a number, "
                            f"got {label!r}")
        if index[key] in labels:
            raise ZoneError(f"{where}: substation {key!r} is listed twice (by index and by name)")
        labels[index[key]] = label
    if missing := [i for i in range(len(sub_names)) if i not in labels]:
        raise ZoneError(f"{where}: {len(missing)} substations have no zone (first: "
                        f"{missing[:5]}): every substation must be listed once")
    order: dict[Any, int] = {}
    zone_of = [order.setdefault(labels[i], len(order)) for i in range(len(sub_names))]
    return checked_partition(np.array(zone_of), line_or, line_ex, connected, where)


#: The named partitions (a path to a JSON partition is the fourth form).
NAMED_ZONES = ("auto", "shared", "areas")


def zone_partition(grid_env: Any, zones: str | Path, planners: int) -> tuple[np.ndarray | None, int]:
    """The zone of every substation for ``zones`` and the number of planners it makes:
    ``shared`` (or one planner, ``auto``) is (None, planners): every planner sees the whole
    grid; ``auto`` splits the graph into ``planners`` zones; ``areas`` takes the grid's own
    areas from its rules; a path reads a partition file. ``planners`` must be 1 (then one
    planner per zone) or the number of zones."""
    from hierzoo import _grid2op

    cls = type(grid_env)
    if zones == "shared" or (zones == "auto" and planners == 1):
        return None, planners
    if zones == "auto":
        return split_zones(cls.n_sub, cls.line_or_to_subid, cls.line_ex_to_subid, planners), planners
    if zones == "areas":
        areas = _grid2op.rule_areas(grid_env)
        if areas is None:
            raise ZoneError(f"zones='areas': {grid_env.env_name}'s rules define no areas "
                            f"({type(_grid2op.game_rules(grid_env)).__name__}): use "
                            "zones='auto' or a zones file (substation -> zone)")
        zone_of = np.empty(cls.n_sub, dtype=int)
        for z, subs in enumerate(areas):
            zone_of[subs] = z
        zone_of = checked_partition(zone_of, cls.line_or_to_subid, cls.line_ex_to_subid,
                                    connected=False)
        where = "zones='areas'"
    else:
        zone_of = read_partition(zones, list(cls.name_sub), cls.line_or_to_subid, cls.line_ex_to_subid)
        where = f"zones file {zones}"
    n = int(zone_of.max()) + 1
    if planners not in (1, n):
        raise ZoneError(f"{where} makes {n} zones: give planners={n} or leave planners out")
    return zone_of, n
