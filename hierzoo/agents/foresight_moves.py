"""Labels of concrete moves: the replanning foresight teacher's own rollouts (issue 23 item 2).

A student of the six intents is bounded by them: the foresight teacher spent on intents
saves 2 of the 14 stress_wide episodes only it saves. Replanning every step and playing one
concrete move at a time (``ForesightPlanner(replan=True)``), it saves all 14
(docs/FORESIGHT.md, "The bound of a student of concrete moves"). :class:`MoveLabeller` is
that teacher, and it writes down what a student of concrete moves would learn from:

- every state it plays at max ρ ≥ ``record_above`` or searches at: the observation (grid2op's
  ``to_vect``), the step, whether it searched, the move it played;
- at each search, the moves rolled out from the real state (the plan that died first, then
  the search's candidates: splits, line switches, redispatches, their joins), each with its
  future: whether it survives the horizon, the steps it lived, its max ρ one step on (what
  a one-step rule would judge it by) and its worst. These are the soft labels: the mass
  goes to the moves whose futures survive.

Moves are kept as grid2op's ``as_serializable_dict`` in JSON, so that any row a student
needs can be built from them later, and nothing read back runs code.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from grid2op.Action import BaseAction
from grid2op.Environment import BaseEnv
from grid2op.Observation import BaseObservation

from hierzoo.agents.foresight import ForesightPlanner, Rollout


def episode_files(run: Path) -> list[Path]:
    """The episode files of a ``train/label_moves.py`` run, in order (an error naming the
    way out when it holds none)."""
    files = sorted((run / "episodes").glob("*.npz"))
    if not files:
        raise FileNotFoundError(f"{run / 'episodes'} holds no episode file: run "
                                f"train/label_moves.py --out {run}")
    return files


def states_with_moves(labels: Mapping[str, np.ndarray], min_lookahead: int = 1) -> np.ndarray:
    """Indices of an episode file's states with rolled-out moves (searched, branch points,
    labelled danger states) whose futures look at least ``min_lookahead`` steps ahead; in
    files written before ``lookahead`` was recorded, the searched states."""
    if "lookahead" not in labels:
        return np.flatnonzero(labels["searched"])
    return np.flatnonzero(labels["lookahead"] >= max(min_lookahead, 1))


def move_json(action: BaseAction) -> str:
    """``action`` as JSON (grid2op's serialisable dict; ``action_space(json.loads(s))``
    gives it back)."""
    return json.dumps(action.as_serializable_dict(), sort_keys=True)


class MoveLabeller(ForesightPlanner):
    """The replanning foresight teacher, recording its states and its root rollouts."""

    name = "foresight_moves"

    def __init__(self, record_above: float = 0.9, branches: bool = False,
                 label_above: float | None = None, **options):
        """``record_above``: states at or above this max ρ are kept even when the teacher
        does not search there (the moves it plays while its plan survives, for a student to
        learn when not to act). ``branches``: keep also the states of the search's branch
        points (a copy's, some steps into a dying sequence) with the moves rolled out there:
        states the teacher did not play, each labelled as the real one (its futures reach
        the search's horizon, ``lookahead`` steps ahead of it). ``label_above``: at every
        state above this max ρ where the teacher does not search (its plan survives), roll
        out its first moves all the same and keep them beside the plan's own: labels of the
        states a deployed student meets in danger, not only of those where the expert's
        rule dies (None: only searched states). ``options``: those of
        :class:`ForesightPlanner`; ``replan`` is always on."""
        super().__init__(**options | {"replan": True})
        if label_above is not None and label_above < record_above:
            raise ValueError(f"label_above {label_above} is below record_above {record_above}: "
                             "a labelled state must be kept")
        self.record_above, self.branches, self.label_above = record_above, branches, label_above
        self._obs: BaseObservation | None = None
        self._searches_before, self._labelled = 0, False
        self.states: list[dict[str, Any]] = []
        """Per kept state: ``obs`` (float32 vector), ``step``, ``searched``, ``played`` (JSON;
        empty at a branch point), ``lookahead`` (steps its rollouts look ahead; 0 where none
        is rolled out)."""
        self.candidates: list[dict[str, Any]] = []
        """Per rolled-out move: ``state`` (its index in :attr:`states`), ``move`` (JSON),
        ``survived``, ``steps`` (lived of the horizon) and ``worst_rho``."""

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.states, self.candidates = [], []

    def _next_action(self, obs: BaseObservation) -> BaseAction:
        searches, step = self.searches, self._step_index
        self._obs, self._searches_before, self._labelled = obs, searches, False
        action = super()._next_action(obs)
        searched = self.searches > searches
        if searched or float(obs.rho.max(initial=0.0)) >= self.record_above:
            rolled = searched or self._labelled
            self._keep(obs, step, searched, move_json(action), self.horizon if rolled else 0)
        else:
            assert not self._pending(), "a search's moves belong to a kept state"
        self._attach()
        return action

    def _about_to_play(self, plan: Rollout) -> None:
        super()._about_to_play(plan)
        obs = self._obs
        if (self.label_above is None or self.searches > self._searches_before or obs is None
                or float(obs.rho.max(initial=0.0)) <= self.label_above or not plan.actions):
            return
        self._labelled = True
        self._note(plan)  # the move the teacher plays, and the future its plan foresees
        for rollout in self._expand(Rollout(), obs, None, self.width, skip=plan.actions[0]):
            rollout.close()  # noted by _expand at the root

    def _search(self, obs: BaseObservation, baseline: Rollout) -> Rollout:
        self._note(baseline)  # the plan that died: the move played had nothing been searched
        return super()._search(obs, baseline)

    def _expand(self, head: Rollout, obs: BaseObservation, node: BaseEnv | None, budget: int,
                skip: BaseAction | None = None) -> list[Rollout]:
        out = super()._expand(head, obs, node, budget, skip)
        if node is None and not head.actions:  # the root: moves from the real state
            for rollout in out:
                self._note(rollout)
        elif self.branches and head.actions:  # a branch point: a state of its own
            lookahead = self.horizon - len(head.actions)
            self._keep(obs, self._step_index + len(head.actions), True, "", lookahead)
            for rollout in out:
                self._note(rollout, state=len(self.states) - 1)
        return out

    # ----- bookkeeping ---------------------------------------------------------------------
    def _keep(self, obs: BaseObservation, step: int, searched: bool, played: str,
              lookahead: int) -> None:
        self.states.append({"obs": obs.to_vect().astype(np.float32), "step": step,
                            "searched": searched, "played": played, "lookahead": lookahead})

    def _note(self, rollout: Rollout, state: int = -1) -> None:
        """A rollout's move (the first after its head's) and its future, for ``state`` (-1:
        the state this step keeps)."""
        at = max(rollout.fixed - 1, 0)  # the move's place in the sequence
        peaks = [float(r.max()) for r in rollout.rhos[at:]]
        self.candidates.append({"state": state, "move": move_json(rollout.actions[at]),
                                "survived": self._survives(rollout), "steps": len(peaks),
                                "first_rho": peaks[0] if peaks else np.inf,
                                "worst_rho": max(peaks, default=np.inf)})

    def _pending(self) -> list[dict[str, Any]]:
        return [c for c in self.candidates if c["state"] < 0]

    def _attach(self) -> None:
        for c in self._pending():
            c["state"] = len(self.states) - 1

    def arrays(self) -> dict[str, np.ndarray]:
        """This episode's labels as plain arrays (``np.savez``; read with
        ``allow_pickle=False``)."""
        obs = (np.stack([s["obs"] for s in self.states]) if self.states
               else np.zeros((0, 0), dtype=np.float32))  # a calm episode keeps no state
        return {
            "obs": obs,
            "step": np.array([s["step"] for s in self.states], dtype=np.int32),
            "searched": np.array([s["searched"] for s in self.states], dtype=bool),
            "lookahead": np.array([s["lookahead"] for s in self.states], dtype=np.int32),
            "played": np.array([s["played"] for s in self.states], dtype=str),
            "cand_state": np.array([c["state"] for c in self.candidates], dtype=np.int32),
            "cand_move": np.array([c["move"] for c in self.candidates], dtype=str),
            "cand_survived": np.array([c["survived"] for c in self.candidates], dtype=bool),
            "cand_steps": np.array([c["steps"] for c in self.candidates], dtype=np.int32),
            "cand_first_rho": np.array([c["first_rho"] for c in self.candidates], dtype=np.float32),
            "cand_worst_rho": np.array([c["worst_rho"] for c in self.candidates], dtype=np.float32),
        }
