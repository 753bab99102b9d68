"""Controllers by name: a planner, a shield and the action layout they play in.

A name is ``PLANNER`` or ``PLANNER+SHIELD``. Planners: the scripted ``donothing``,
``reconnect`` (grid2op's RecoPowerlineAgent: reconnect a line whenever one can be),
``random`` (uniform over the flat mask), ``expert`` (:mod:`hierzoo.agents.expert`;
``expert_ranked`` simulates in danger only the 3 candidates the shipped
``checkpoints/expert_ranker.pt``, or the ranker given as its checkpoint, ranks first,
``train/rank_expert.py``) and ``teacher``
(:mod:`hierzoo.agents.teacher`, which plays intents; ``teacher_act``
never does nothing in danger when an intent grounds, ``teacher_dp`` adds 0.05 to a
disconnection's score), ``optim`` (:mod:`hierzoo.agents.optim`: redispatch, curtailment and
storage sized by a convex program, after l2rpn-baselines' OptimCVXPY; it plays intents
too, offering its own action as the ``redispatch`` one), the teacher ``foresight``
(:mod:`hierzoo.agents.foresight`: plans 12 steps ahead on copies of the real future, a
privilege no deployed planner has, :mod:`hierzoo.agents.privileged`; ``foresight_intents``
scores the intents the same way, :mod:`hierzoo.agents.foresight_labels`;
``foresight_forecast`` runs the same search on forecast envs built from the observation, no
privilege, :mod:`hierzoo.agents.forecast_foresight`), and the
learned ``flat`` and ``hier``, loaded from the shipped ``checkpoints/flat.pt`` /
``checkpoints/hier.pt`` (:mod:`hierzoo.data`; or ``checkpoint=``) by :func:`load_planner`, and
``guided`` (:mod:`hierzoo.agents.guided`: a hierarchical policy ranks, a bounded search decides). Shields: any
of :data:`hierzoo.shields.SHIELDS`; ``shield`` means ``simulate`` (so ``random+shield`` is
the paper's "Random Safe" / "CBF-only" baseline). No shield means ``none``.

``planners=N`` (``--planners N`` on the command line) runs the controller as N zonal
planners (``zones="auto"``: one connected zone each, proposals merged within the grid's
limits): a scripted planner acts on its zone's lines and substations (the expert judges
danger on its zone's lines, :mod:`hierzoo.agents.expert`), a learned one shares its weights
over every zone (its rows are size-agnostic). The controller is then named
``NAME@N`` (``expert@4``), so runs with 1, 2 and 4 planners sit side by side in one table;
``NAME@N`` is also accepted as a name.

A :class:`ControllerSpec` is small and picklable: evaluation workers rebuild the planner
from it, so a learned checkpoint is validated once up front and loaded once per worker.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hierzoo.agents.candidate_rows import load_ranker, shipped_ranker
from hierzoo.agents.expert import ExpertPlanner
from hierzoo.agents.forecast_foresight import ForecastForesight, WatchfulForecastForesight
from hierzoo.agents.foresight import ForesightPlanner
from hierzoo.agents.foresight_labels import IntentForesight
from hierzoo.agents.guided import GuidedPlanner
from hierzoo.agents.move_student import MoveStudent
from hierzoo.agents.optim import OptimPlanner
from hierzoo.agents.planners import DoNothingPlanner, Planner, RandomPlanner, ReconnectPlanner
from hierzoo.agents.policy import (
    CheckpointError,
    PolicyPlanner,
    check_planners,
    checkpoint_file,
    load_checkpoint,
    load_policy,
)
from hierzoo.agents.teacher import ActingTeacher, CautiousTeacher, SearchTeacher
from hierzoo.data import CHECKPOINTS, data_dir
from hierzoo.shields import SHIELDS

#: Candidates ``expert_ranked`` simulates in danger (beside do nothing).
RANK_TOP = 3


def ranked_expert() -> ExpertPlanner:
    """The expert simulating in danger only the shipped ranker's 3 best candidates."""
    return ExpertPlanner(ranker=shipped_ranker(), rank_top=RANK_TOP)


#: Scripted planners and the layout they play in (flat: concrete actions, no grounding).
SCRIPTED: dict[str, Callable[[], Planner]] = {
    "donothing": DoNothingPlanner,
    "reconnect": ReconnectPlanner,
    "random": RandomPlanner,
    "expert": ExpertPlanner,
    "expert_ranked": ranked_expert,
    "teacher": SearchTeacher,
    "teacher_act": ActingTeacher,
    "teacher_dp": CautiousTeacher,
    "optim": OptimPlanner,
    "foresight": ForesightPlanner,  # teacher only: sees the real future (agents/privileged.py)
    "foresight_intents": IntentForesight,  # the same, scoring the student's intents (labels)
    "foresight_forecast": ForecastForesight,  # the same search on forecasts: no privilege
    "foresight_forecast_watch": WatchfulForecastForesight,  # the same, only at max rho >= 0.9
}
#: Students of concrete moves: no shipped file, their checkpoint is required.
STUDENTS: dict[str, type[MoveStudent]] = {"move_student": MoveStudent}
#: Learned planners: the layout their checkpoint must have been trained in.
LEARNED: dict[str, str] = {"flat": "flat", "hier": "hierarchical", "guided": "hierarchical"}
SHIELD_ALIASES: dict[str, str] = {"shield": "simulate"}
#: The shipped planners (a checkout's top-level ``checkpoints`` links here).
CHECKPOINT_DIR = data_dir() / CHECKPOINTS


def load_planner(checkpoint: str | Path, search: bool = False) -> PolicyPlanner:
    """The planner a checkpoint deploys: the policy-guided bounded search
    (:class:`~hierzoo.agents.guided.GuidedPlanner`) when the checkpoint holds a ``search``
    key (the shipped ``hier.pt``, with those options) or ``search`` asks for it (the
    ``guided`` controller), else the network alone."""
    net, data = load_policy(checkpoint)  # read once
    planner = GuidedPlanner if search or "search" in data else PolicyPlanner
    return planner.from_policy(net, data, checkpoint)


class UnknownControllerError(ValueError):
    """A controller name that names no planner or no shield."""


@dataclass(frozen=True)
class ControllerSpec:
    """Everything needed to rebuild one controller in any process."""

    name: str
    planner: str
    shield: str
    mode: str
    checkpoint: str | None = None
    planners: int = 1
    """Zonal planner agents the controller runs as (one connected zone each)."""

    def make_planner(self) -> Planner:
        if self.planner in STUDENTS:
            assert self.checkpoint is not None
            return STUDENTS[self.planner].from_checkpoint(self.checkpoint)
        if self.planner in SCRIPTED:
            if self.checkpoint is not None:  # expert_ranked with a ranker of its own
                return ExpertPlanner(ranker=load_ranker(self.checkpoint), rank_top=RANK_TOP)
            return SCRIPTED[self.planner]()
        assert self.checkpoint is not None
        return load_planner(self.checkpoint, search=self.planner == "guided")

    def env_kwargs(self) -> dict[str, Any]:
        """Options of :class:`hierzoo.raw_env` this controller needs."""
        if self.planners == 1:
            return {"mode": self.mode, "shield": self.shield}
        return {"mode": self.mode, "shield": self.shield, "planners": self.planners,
                "zones": "auto"}

    def describe(self) -> dict[str, Any]:
        """What a results file records about the controller."""
        out: dict[str, Any] = {"name": self.name, "planner": self.planner,
                               "shield": self.shield, "mode": self.mode}
        if self.planners != 1:
            out["planners"] = self.planners
        if self.checkpoint is not None:
            digest = hashlib.sha256(Path(self.checkpoint).read_bytes()).hexdigest()
            out.update(checkpoint=self.checkpoint, checkpoint_sha256=digest)
        return out


def _unknown(name: str, why: str) -> UnknownControllerError:
    planners = ", ".join([*SCRIPTED, *LEARNED, *STUDENTS])
    shields = ", ".join([*SHIELDS, *SHIELD_ALIASES])
    return UnknownControllerError(f"unknown controller {name!r} ({why}): use PLANNER or "
                                  f"PLANNER+SHIELD, planners {planners}; shields {shields}")


def split_planners(name: str, planners: int | None = None) -> tuple[str, int]:
    """``NAME@N`` → (``NAME``, N); a plain name takes ``planners`` (default 1)."""
    base, at, count = name.partition("@")
    if not at:
        n = 1 if planners is None else planners
    elif not count.isdigit():
        raise _unknown(name, f"'@{count}' is not a number of planners")
    elif planners is not None and int(count) != planners:
        raise UnknownControllerError(f"controller {name!r} says {count} planners, --planners "
                                     f"says {planners}: give one of them")
    else:
        n = int(count)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise UnknownControllerError(f"--planners must be an integer >= 1, got {n!r}")
    return base, n


def resolve_controller(name: str, checkpoint: str | Path | None = None,
                       planners: int | None = None) -> ControllerSpec:
    """Parse and validate a controller name; a learned one's checkpoint is checked here.

    ``planners`` (or a ``NAME@N`` name) runs it as that many zonal planners; the spec is
    then named ``NAME@N``. Raises :class:`UnknownControllerError` for a bad name and
    :class:`~hierzoo.agents.policy.CheckpointError` for a missing, corrupt or mismatched
    checkpoint (or one that cannot run as ``planners`` planners).
    """
    base, n = split_planners(name, planners)
    spec = _resolve(base, checkpoint)
    if n == 1:
        return spec
    if spec.checkpoint is not None and spec.planner in LEARNED:
        check_planners(load_checkpoint(spec.checkpoint), n, spec.checkpoint)
    return replace(spec, name=f"{base}@{n}", planners=n)


def _resolve(name: str, checkpoint: str | Path | None) -> ControllerSpec:
    parts = name.split("+")
    if len(parts) > 2 or not all(parts):
        raise _unknown(name, "expected one '+' at most")
    planner = parts[0]
    shield = SHIELD_ALIASES.get(parts[1], parts[1]) if len(parts) == 2 else "none"
    if planner not in SCRIPTED and planner not in LEARNED and planner not in STUDENTS:
        raise _unknown(name, f"no planner {planner!r}")
    if shield not in SHIELDS:
        raise _unknown(name, f"no shield {parts[1]!r}")
    if planner in STUDENTS:
        if checkpoint is None:
            raise UnknownControllerError(f"controller {name!r} needs --checkpoint STUDENT, a "
                                         "student.pt of train/imitate_moves.py (none is shipped)")
        MoveStudent.from_checkpoint(checkpoint)  # one clear error, before any worker
        return ControllerSpec(name, planner, shield, MoveStudent.mode, str(Path(checkpoint).resolve()))
    if planner in SCRIPTED:
        if checkpoint is not None and planner == "expert_ranked":
            load_ranker(checkpoint)  # checked here: one clear error, before any worker starts
            return ControllerSpec(name, planner, shield, "flat", str(Path(checkpoint).resolve()))
        if checkpoint is not None:
            raise UnknownControllerError(f"controller {name!r} is scripted: it takes no "
                                         "checkpoint (expert_ranked takes a ranker)")
        mode = getattr(SCRIPTED[planner], "mode", "flat")  # the teacher chooses intents
        return ControllerSpec(name, planner, shield, mode)
    default = "hier" if planner == "guided" else planner
    path = (checkpoint_file(checkpoint) if checkpoint is not None
            else CHECKPOINT_DIR / f"{default}.pt")
    data = load_checkpoint(path)
    mode = data.get("mode", LEARNED[planner])
    if mode != LEARNED[planner]:
        raise CheckpointError(f"checkpoint {path} holds a {mode} policy, controller {name!r} "
                              f"needs a {LEARNED[planner]} one")
    load_planner(path, search=planner == "guided")  # the weights must fit the network too
    return ControllerSpec(name, planner, shield, mode, str(path.resolve()))
