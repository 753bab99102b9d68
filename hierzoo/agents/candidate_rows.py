"""Rows of concrete candidates that cost no power flow, and a ranker that scores them.

In danger the expert simulates every candidate on its list, about 26 on case14, to keep
the one predicted least loaded: the cost of a move in a long overload (docs/FORESIGHT.md).
A ranker learned from those simulations (``train/rank_expert.py``) orders the same list
from the observation alone, so that only its first few need simulating.

One row per flat candidate (do nothing, a line switch, a catalogued split), built from the
observation with no power flow; the width is the same on every grid (size-agnostic):

| columns | what |
|---|---|
| 0–3 | kind, one-hot: do nothing, disconnection, reconnection, split |
| 4–7 | the grid: max ρ, second max ρ, share of lines above ρ 1, share of lines out |
| 8–11 | a line switch: the line's ρ, is it the most loaded, its rank by ρ (0 first, share of lines), hops from the most loaded line's ends (/5) |
| 12–23 | a split: share of connected elements moved to busbar 2, the net power moved (share of the substation's), max ρ of the lines moved and of those kept, max ρ at the substation, is the substation at the most loaded line, is that line moved, hops from it (/5), is the substation split now, is the split its present state, the smaller busbar's share of the lines, is a generator moved |
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from grid2op.Observation import BaseObservation
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import shortest_path
from torch import nn

from hierzoo.actions.catalog import Topology
from hierzoo.actions.layout import FlatLayout
from hierzoo.agents.policy import CheckpointError, save_checkpoint
from hierzoo.data import CHECKPOINTS, data_dir

RANKER_FORMAT = "hierzoo-ranker-v1"
#: The shipped ranker (``checkpoints/expert_ranker.pt``, made by ``train/rank_expert.py``).
RANKER_FILE = "expert_ranker.pt"
KINDS = ("do_nothing", "disconnect_line", "reconnect_line", "topology")
ROW_DIM = 24
HOPS_SCALE = 5.0


#: Substation hops per grid (observation class): a grid's lines do not move.
_HOPS: dict[type, np.ndarray] = {}


def substation_hops(obs: BaseObservation) -> np.ndarray:
    """(n_sub, n_sub) hops between substations over every line, in or out (99: none),
    computed once per grid."""
    key = type(obs)
    if key not in _HOPS:
        n = obs.n_sub
        graph = coo_matrix((np.ones(obs.n_line), (obs.line_or_to_subid, obs.line_ex_to_subid)),
                           shape=(n, n))
        hops = shortest_path(graph, directed=False, unweighted=True)
        _HOPS[key] = np.where(np.isfinite(hops), hops, 99).astype(int)
    return _HOPS[key]


def _element_power(obs: BaseObservation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per topology position: power leaving the bus (MW), element kind (1 load, 2 generator,
    3 line end, 4 storage) and the line of a line end (-1 otherwise)."""
    cls = type(obs)
    p, kind = np.zeros(cls.dim_topo), np.zeros(cls.dim_topo, dtype=int)
    line = np.full(cls.dim_topo, -1)
    for pos, value, k in ((cls.load_pos_topo_vect, obs.load_p, 1), (cls.gen_pos_topo_vect, -obs.gen_p, 2),
                          (cls.line_or_pos_topo_vect, obs.p_or, 3), (cls.line_ex_pos_topo_vect, obs.p_ex, 3),
                          (cls.storage_pos_topo_vect, obs.storage_power, 4)):
        p[pos], kind[pos] = value, k
    line[cls.line_or_pos_topo_vect] = line[cls.line_ex_pos_topo_vect] = np.arange(obs.n_line)
    return p, kind, line


def candidate_rows(obs: BaseObservation, layout: FlatLayout, topologies: tuple[Topology, ...],
                   indices: list[int], hops: np.ndarray) -> np.ndarray:
    """(len(indices), ROW_DIM) rows of the flat candidates ``indices`` at ``obs``."""
    rho = np.asarray(obs.rho, dtype=float)
    hot = int(np.argmax(rho))
    hot_subs = (int(obs.line_or_to_subid[hot]), int(obs.line_ex_to_subid[hot]))
    rank = np.empty(rho.size)
    rank[np.argsort(-rho, kind="stable")] = np.arange(rho.size) / rho.size
    grid = (rho.max(), np.sort(rho)[-2] if rho.size > 1 else 0.0, (rho > 1.0).mean(),
            (~obs.line_status).mean())
    starts = np.concatenate([[0], np.cumsum(type(obs).sub_info)[:-1]])
    power, kind, line_at = _element_power(obs)
    rows = np.zeros((len(indices), ROW_DIM))
    for r, index in enumerate(indices):
        what, target = layout.decode(index)
        row = rows[r]
        row[KINDS.index(what)] = 1.0
        row[4:8] = grid
        if what in ("disconnect_line", "reconnect_line"):
            ends = (obs.line_or_to_subid[target], obs.line_ex_to_subid[target])
            row[8:12] = (rho[target], float(target == hot), rank[target],
                         min(hops[s, h] for s in ends for h in hot_subs) / HOPS_SCALE)
        elif what == "topology":
            split = topologies[target]
            at = slice(starts[split.sub], starts[split.sub] + len(split.buses))
            now = obs.topo_vect[at]
            on = now > 0
            moved = (np.asarray(split.buses) == 2) & on
            is_line = (kind[at] == 3) & on
            line_rho = np.where(is_line, rho[np.maximum(line_at[at], 0)], 0.0)
            lines_kept, lines_moved = int((is_line & ~moved).sum()), int((is_line & moved).sum())
            row[12:24] = (
                moved.sum() / max(on.sum(), 1),
                abs(power[at][moved].sum()) / (np.abs(power[at][on]).sum() + 1e-6),
                line_rho[moved].max(initial=0.0), line_rho[~moved].max(initial=0.0),
                line_rho.max(initial=0.0), float(split.sub in hot_subs),
                float(np.any(line_at[at][moved] == hot)),
                min(hops[split.sub, h] for h in hot_subs) / HOPS_SCALE,
                float(np.any(now == 2)), float(np.array_equal(np.where(on, now, 0), np.where(on, split.buses, 0))),
                min(lines_kept, lines_moved) / max(lines_kept + lines_moved, 1),
                float(np.any((kind[at] == 2) & moved)),
            )
    return rows


class CandidateRanker(nn.Module):
    """Scores candidate rows (higher: simulate sooner); one network for every grid.

    With ``members`` > 1 it is a deep ensemble: networks of their own initialisation, each
    trained alone (``train/rank_expert.py --members``), whose scores are averaged. One
    network's order moves with its training seed (issue 23: behind three seeds the forecast
    search saved 70, 64 and 66 of stress_wide); an average moves less."""

    def __init__(self, hidden: int = 64, members: int = 1, row_dim: int = ROW_DIM):
        """``row_dim``: the rows' width (:data:`ROW_DIM` for the expert's candidates; a
        student of concrete moves scores wider ones, :mod:`hierzoo.agents.move_rows`)."""
        super().__init__()
        if members < 1:
            raise ValueError(f"members must be >= 1, got {members}")
        self.hidden, self.members, self.row_dim = hidden, members, row_dim
        self.nets = nn.ModuleList(
            nn.Sequential(nn.Linear(row_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden),
                          nn.Tanh(), nn.Linear(hidden, 1)) for _ in range(members))

    def forward(self, rows: torch.Tensor, member: int | None = None) -> torch.Tensor:
        """Scores of ``rows``: one member's (``member``), else the members' mean."""
        if member is not None:
            return self.nets[member](rows).squeeze(-1)
        return torch.stack([net(rows).squeeze(-1) for net in self.nets]).mean(dim=0)

    def config(self) -> dict[str, int]:
        return {"hidden": self.hidden, "members": self.members, "row_dim": self.row_dim}

    @torch.no_grad()
    def order(self, rows: np.ndarray) -> np.ndarray:
        """Row positions, best first."""
        scores = self(torch.as_tensor(rows, dtype=torch.float32)).numpy()
        return np.argsort(-scores, kind="stable")


def save_ranker(path: str | os.PathLike, ranker: CandidateRanker, **meta: Any) -> None:
    """Write ``ranker`` and plain metadata atomically (tensors and plain types only)."""
    save_checkpoint(path, {"format": RANKER_FORMAT, "model": ranker.state_dict(),
                           "config": ranker.config(), **meta})


def load_ranker(path: str | os.PathLike, row_dim: int = ROW_DIM) -> CandidateRanker:
    """The ranker in a file :func:`save_ranker` wrote, in eval mode; any problem is one
    :class:`~hierzoo.agents.policy.CheckpointError` (the file is read as data: torch's safe
    loader, nothing in it runs)."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"ranker {path} does not exist: train one with "
                              "train/rank_expert.py") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a bad file
        raise CheckpointError(f"ranker {path} is corrupt, not a torch file or holds more than "
                              f"tensors ({type(exc).__name__}): retrain it") from None
    if not isinstance(data, dict) or data.get("format") != RANKER_FORMAT:
        raise CheckpointError(f"{path} is not a hierzoo candidate ranker ({RANKER_FORMAT})")
    config = data.get("config")
    if not isinstance(config, dict) or config.get("row_dim") != row_dim:
        raise CheckpointError(f"ranker {path} scores rows of another width than {row_dim}: retrain it")
    try:
        ranker = CandidateRanker(hidden=int(config["hidden"]), members=int(config.get("members", 1)),
                                 row_dim=row_dim)
        model = data["model"]
        if "members" not in config:  # a one-network file of before ensembles: its keys were net.*
            model = {k.replace("net.", "nets.0.", 1): v for k, v in model.items()}
        ranker.load_state_dict(model)
    except (RuntimeError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"ranker {path} holds weights of another shape "
                              f"({type(exc).__name__}): retrain it") from None
    return ranker.eval()


def ranker_path(name: str) -> Path:
    """The file of a ranker shipped in ``checkpoints/``, or ``name`` itself when it is a
    path (it holds a directory separator)."""
    return Path(name) if os.sep in name or "/" in name else data_dir() / CHECKPOINTS / name


def shipped_ranker(name: str = RANKER_FILE) -> CandidateRanker:
    """A ranker shipped in ``checkpoints/`` (:data:`RANKER_FILE` by default) or at the path
    ``name``."""
    return load_ranker(ranker_path(name))
