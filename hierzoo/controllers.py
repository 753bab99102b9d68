"""Controllers by name: one table of planners, a shield after them, and how many run.

A controller is ``PLANNER``, ``PLANNER+SHIELD`` or either with ``@N`` (``expert@4``: N
zonal planners, one connected zone each), ``@areas`` (a planner per area of the grid's own
rules) or ``@FILE.json`` (a planner per zone of a partition file), then optionally the
coordination words of :data:`COORDINATION` (``hier+safer@areas,seq``, ``@2,nojudge``: on
by default are :data:`ZONAL_DEFAULTS`, judge and idle). Proposals are
merged as the grid's rules allow; a learned planner shares its weights over the zones. The planners are the rows of
:data:`REGISTRY` (``python eval/evaluate.py --list`` prints them), the shields those of
:data:`hierzoo.shields.SHIELDS`; no shield means ``none``. An alias (:data:`SHIELD_ALIASES`:
``shield`` for ``simulate``, the paper's word) is made canonical first, so
``hier+shield`` and ``hier+simulate`` are one controller, run once.

Any grid2op ``BaseAgent`` plays as ``agent:MODULE:CLASS`` (``agent:grid2op.Agent:DoNothingAgent
+safer``: built as ``CLASS(action_space)``, its action the proposal; see
:mod:`hierzoo.planners.external`). Your own planner joins the table with
:func:`register_planner`::

    from hierzoo.controllers import register_planner
    register_planner("cautious", CautiousPlanner, doc="my operator's rule", mode="flat")
    # then: resolve_controller("cautious+safer"), or evaluate.py's --controller

A :class:`ControllerSpec` is small and picklable: evaluation workers rebuild the planner
from it, so a learned checkpoint is validated once up front and loaded once per worker.
Nothing here imports torch or cvxpy until a planner that needs them is made.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from hierzoo.data import CHECKPOINTS, data_dir
from hierzoo.planner import Planner
from hierzoo.shields import SHIELDS

#: The shipped planners' folder (a checkout's top-level ``checkpoints`` links here).
CHECKPOINT_DIR = data_dir() / CHECKPOINTS
#: Names that mean another (canonical) one: shields, then planners.
SHIELD_ALIASES: dict[str, str] = {"shield": "simulate"}
PLANNER_ALIASES: dict[str, str] = {"teacher_dp": "teacher"}
MODES = ("flat", "hierarchical")


class UnknownControllerError(ValueError):
    """A controller name that names no planner or no shield."""


@dataclass(frozen=True)
class PlannerEntry:
    """One row of the registry: a planner's name, what it is, and how to make it."""

    name: str
    doc: str
    """What it is, in one line."""
    mode: str
    """The action layout it plays in: ``flat`` (concrete actions) or ``hierarchical`` (intents)."""
    factory: Callable[..., Planner]
    """``factory()`` makes it; with a checkpoint, ``factory(path)``."""
    checkpoint: str | None = None
    """The shipped checkpoint it loads by default (a file of ``checkpoints/``); None: it takes
    no checkpoint."""

    @property
    def learned(self) -> bool:
        return self.checkpoint is not None


REGISTRY: dict[str, PlannerEntry] = {}


def register_planner(name: str, factory: Callable[..., Planner], *, doc: str,
                     mode: str = "flat", checkpoint: str | None = None,
                     replace_existing: bool = False) -> PlannerEntry:
    """Add a planner to the table, so every script and :func:`resolve_controller` know it.

    ``factory()`` returns a new :class:`~hierzoo.planner.Planner` (a class will do); with
    ``checkpoint`` (the file it loads by default, in ``checkpoints/`` or a path) it is
    called as ``factory(path)``, ``path`` being that file or the user's ``--checkpoint``.
    ``factory`` must be importable by name (a module-level function or class) for worker
    processes to rebuild it. Registering a taken name raises unless ``replace_existing``."""
    if not name or not name.replace("_", "").isalnum() or name in PLANNER_ALIASES:
        raise ValueError(f"planner name {name!r}: use letters, digits and '_' (not an alias)")
    if name in REGISTRY and not replace_existing:
        raise ValueError(f"planner {name!r} is registered already (replace_existing=True "
                         "replaces it)")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if not callable(factory):
        raise ValueError(f"factory of planner {name!r} must be callable, got {factory!r}")
    entry = PlannerEntry(name, " ".join(doc.split()), mode, factory, checkpoint)
    REGISTRY[name] = entry
    return entry


def available() -> list[PlannerEntry]:
    """Every registered planner, in the table's order."""
    return list(REGISTRY.values())


def listing() -> str:
    """The registry as a Markdown table, then the shields (``evaluate.py --list``)."""
    rows = ["| planner | layout | checkpoint | what it is |", "|---|---|---|---|"]
    rows += [f"| `{e.name}` | {e.mode} | {e.checkpoint or '-'} | {e.doc} |" for e in available()]
    shields = [f"| `{name}` | {' '.join((cls.__doc__ or '').split('.')[0].split())} |"
               for name, cls in SHIELDS.items()]
    aliases = ", ".join(f"`{a}` = `{c}`" for a, c in {**SHIELD_ALIASES, **PLANNER_ALIASES}.items())
    return "\n".join([*rows, "", "| shield | what it does |", "|---|---|", *shields, "",
                      "A controller is PLANNER or PLANNER+SHIELD, either with @N (N zonal "
                      "planners), @areas or @FILE.json, or agent:MODULE:CLASS[+SHIELD] (any "
                      f"grid2op agent). Aliases: {aliases}."]) + "\n"


# ----- the shipped planners (imported only when made) --------------------------------------
def _make(where: str, *args: Any) -> Planner:
    """``module:Class(*args)``, the module imported now: a picklable factory's body."""
    module, _, name = where.partition(":")
    return getattr(importlib.import_module(module), name)(*args)


def lazy(where: str) -> Callable[..., Planner]:
    """A factory of ``module:Class`` that imports the module only when it makes a planner
    (so listing or resolving names loads no torch, no cvxpy), and pickles by name."""
    return functools.partial(_make, where)


def load_planner(checkpoint: str | Path) -> Planner:
    """The planner a checkpoint deploys: the policy-guided bounded search
    (:class:`~hierzoo.planners.guided.GuidedPlanner`) when it holds a ``search`` key (the
    shipped ``hier.pt``), else the network alone (:class:`~hierzoo.planners.policy.PolicyPlanner`)."""
    from hierzoo.planners.guided import GuidedPlanner
    from hierzoo.planners.policy import PolicyPlanner, load_policy

    net, data = load_policy(checkpoint)  # read once
    planner = GuidedPlanner if "search" in data else PolicyPlanner
    return planner.from_policy(net, data, checkpoint)


for _row in (
    ("donothing", lazy("hierzoo.planners.scripted:DoNothingPlanner"), "flat", None, "never acts: the reference every table starts from"),
    ("reconnect", lazy("hierzoo.planners.scripted:ReconnectPlanner"), "flat", None, "reconnects a line whenever one can be "
     "(grid2op's RecoPowerlineAgent)"),
    ("random", lazy("hierzoo.planners.scripted:RandomPlanner"), "flat", None, "uniform over the legal actions (the paper's random "
     "planner)"),
    ("expert", lazy("hierzoo.planners.expert:ExpertPlanner"), "flat", None, "the scripted operator: in danger, simulates about 26 "
     "reconnections, splits and disconnections and keeps the least loaded"),
    ("optim", lazy("hierzoo.planners.optim:OptimPlanner"), "hierarchical", None, "redispatch, curtailment and storage sized by a "
     "convex DC program (after l2rpn-baselines' OptimCVXPY)"),
    ("teacher", lazy("hierzoo.planners.teacher:SearchTeacher"), "hierarchical", None, "grounds every intent in danger, keeps the "
     "least loaded (a disconnection pays 0.05): the search hier.pt imitates"),
    ("flat", load_planner, "flat", "flat.pt", "flat PPO over concrete actions (the paper's "
     "Flat RL)"),
    ("hier", load_planner, "hierarchical", "hier.pt", "the shipped planner: an imitated "
     "intent policy ranks, a bounded search decides in danger, optim's move among its candidates"),
    ("hier_ppo", load_planner, "hierarchical", "hier_ppo.pt", "hierarchical PPO over intents, "
     "the network alone (the paper's recipe)"),
):
    register_planner(_row[0], _row[1], mode=_row[2], checkpoint=_row[3], doc=_row[4])


# ----- names -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControllerSpec:
    """Everything needed to rebuild one controller in any process."""

    name: str
    planner: str
    shield: str
    mode: str
    checkpoint: str | None = None
    planners: int = 1
    """Zonal planner agents the controller runs as (0: one per zone of ``zones``)."""
    factory: Callable[..., Planner] | None = None
    """The registry's factory (carried, so a worker needs no registration of its own)."""
    zonal: Zonal | None = None
    """How several planners split the grid and are coordinated (None: one planner)."""

    def make_planner(self) -> Planner:
        factory = self.factory or REGISTRY[self.planner].factory
        return factory() if self.checkpoint is None else factory(self.checkpoint)

    def env_kwargs(self) -> dict[str, Any]:
        """Options of :class:`hierzoo.raw_env` this controller needs."""
        out: dict[str, Any] = {"mode": self.mode, "shield": self.shield}
        return out if self.zonal is None else out | self.zonal.env_kwargs()

    def describe(self) -> dict[str, Any]:
        """What a results file records about the controller."""
        out: dict[str, Any] = {"name": self.name, "planner": self.planner,
                               "shield": self.shield, "mode": self.mode}
        if self.zonal is not None:  # a planner per zone: the records say how many
            out.update(**({"planners": self.planners} if self.planners else {}),
                       **self.zonal.describe())
        if self.checkpoint is not None:
            digest = hashlib.sha256(Path(self.checkpoint).read_bytes()).hexdigest()
            out.update(checkpoint=self.checkpoint, checkpoint_sha256=digest)
        return out


def _unknown(name: str, why: str) -> UnknownControllerError:
    return UnknownControllerError(
        f"unknown controller {name!r} ({why}): use PLANNER or PLANNER+SHIELD, planners "
        f"{', '.join(REGISTRY)} or agent:MODULE:CLASS (a grid2op agent); shields "
        f"{', '.join(SHIELDS)} (python eval/evaluate.py --list)")


#: What a controller name starts with to name any grid2op agent (``agent:MODULE:CLASS``,
#: :mod:`hierzoo.planners.external`).
AGENT_PREFIX = "agent:"
#: Coordination of zonal planners, by the words a name may carry (``@areas,judge``).
COORDINATION = {"judge": "judge_merge", "idle": "idle_zones", "seq": "sequential"}
#: What ``@...`` turns on when it names no coordination word: chosen on ``idf_val``, where
#: ``hier+safer@areas`` with ``judge`` and ``idle`` survived as the single planner does at
#: the fewest power flows (docs/ZONES.md); ``seq`` bought nothing there for its flows.
ZONAL_DEFAULTS: frozenset[str] = frozenset({"judge", "idle"})


@dataclass(frozen=True)
class Zonal:
    """How several planners run: their zones (``auto`` with ``planners``, ``areas``, or a
    JSON partition file) and the coordination words of :data:`COORDINATION` in force."""

    zones: str
    coordination: frozenset[str] = ZONAL_DEFAULTS
    planners: int = 0

    @property
    def suffix(self) -> str:
        """``@N``, ``@areas`` or ``@FILE``, then the words that differ from the defaults."""
        where = str(self.planners) if self.zones == "auto" else self.zones
        words = [w if w in self.coordination else f"no{w}" for w in COORDINATION
                 if (w in self.coordination) != (w in ZONAL_DEFAULTS)]
        return "@" + ",".join([where, *words])

    def env_kwargs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"zones": self.zones} | {
            option: word in self.coordination for word, option in COORDINATION.items()}
        return out | ({"planners": self.planners} if self.planners else {})

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"zones": self.zones, "coordination": sorted(self.coordination)}
        if self.zones not in ("auto", "areas"):  # a partition file: which one, exactly
            out["zones_sha256"] = hashlib.sha256(Path(self.zones).read_bytes()).hexdigest()
        return out


def split_planners(name: str, planners: int | None = None) -> tuple[str, Zonal | None]:
    """``NAME@N`` / ``NAME@areas`` / ``NAME@FILE.json``, each optionally followed by
    coordination words (``,judge``, ``,noidle``) → (``NAME``, its :class:`Zonal`); a plain
    name takes ``planners`` (default 1: no zones, None)."""
    base, at, rest = name.partition("@")
    if not at:
        n = 1 if planners is None else planners
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise UnknownControllerError(f"--planners must be an integer >= 1, got {n!r}")
        return base, None if n == 1 else Zonal("auto", planners=n)
    where, *words = rest.split(",")
    on = set(ZONAL_DEFAULTS)
    for word in words:
        if word in COORDINATION:
            on.add(word)
        elif word.startswith("no") and word[2:] in COORDINATION:
            on.discard(word[2:])
        else:
            raise _unknown(name, f"no coordination {word!r}: use {', '.join(COORDINATION)} or "
                                 "no+word")
    if where.isdigit():
        if planners is not None and int(where) != planners:
            raise UnknownControllerError(f"controller {name!r} says {where} planners, "
                                         f"--planners says {planners}: give one of them")
        if int(where) < 1:
            raise UnknownControllerError(f"--planners must be an integer >= 1, got {where}")
        return base, Zonal("auto", frozenset(on), int(where))
    if planners is not None:
        raise UnknownControllerError(f"controller {name!r} runs a planner per zone: drop "
                                     "--planners")
    if where != "areas" and not (where.endswith(".json") and Path(where).is_file()):
        raise _unknown(name, f"'@{where}' is neither a number of planners, 'areas' nor a "
                             "JSON partition file that exists")
    return base, Zonal(where, frozenset(on))


def canonical_name(name: str) -> str:
    """``name`` with its aliases replaced (``hier+shield@2`` → ``hier+simulate@2``) and its
    coordination words in order, defaults left out: how runs and records are keyed, so that
    one controller is never played twice."""
    base, at, rest = name.partition("@")
    planner, plus, shield = base.partition("+")
    planner, shield = PLANNER_ALIASES.get(planner, planner), SHIELD_ALIASES.get(shield, shield)
    head = planner if shield == "none" else planner + plus + shield
    try:
        zonal = split_planners("x" + at + rest)[1] if at else None
    except UnknownControllerError:  # unchecked: resolve_controller says what is wrong
        return head + at + rest
    return head + (zonal.suffix if zonal is not None else "")


def resolve_controller(name: str, checkpoint: str | Path | None = None,
                       planners: int | None = None) -> ControllerSpec:
    """Parse and validate a controller name; a learned one's checkpoint is checked here.

    ``planners`` (or a ``NAME@N`` name) runs it as that many zonal planners; the spec is
    then named ``NAME@N``. Raises :class:`UnknownControllerError` for a bad name and
    :class:`~hierzoo.planners.policy.CheckpointError` for a missing, corrupt or mismatched
    checkpoint (or one that cannot run as ``planners`` planners).
    """
    base, zonal = split_planners(canonical_name(name), planners)
    spec = _resolve(base, checkpoint)
    if zonal is None:
        return spec
    if spec.planner.startswith(AGENT_PREFIX):
        raise UnknownControllerError(f"controller {name!r}: a grid2op agent acts on the whole "
                                     "grid, as one planner: drop the '@...'")
    if "seq" in zonal.coordination and spec.mode != "hierarchical":
        raise UnknownControllerError(f"controller {name!r}: 'seq' grounds intents beside the "
                                     f"earlier planners' and {base!r} chooses concrete actions "
                                     "(flat mode): drop ',seq'")
    if spec.checkpoint is not None and zonal.planners:
        from hierzoo.planners.policy import check_planners, load_checkpoint

        check_planners(load_checkpoint(spec.checkpoint), zonal.planners, spec.checkpoint)
    return replace(spec, name=base + zonal.suffix, planners=zonal.planners, zonal=zonal)


def _resolve(name: str, checkpoint: str | Path | None) -> ControllerSpec:
    parts = name.split("+")
    if len(parts) > 2 or not all(parts):
        raise _unknown(name, "expected one '+' at most")
    planner, shield = parts[0], parts[1] if len(parts) == 2 else "none"
    agent = planner.startswith(AGENT_PREFIX)
    if not agent and planner not in REGISTRY:
        raise _unknown(name, f"no planner {planner!r}")
    if shield not in SHIELDS:
        raise _unknown(name, f"no shield {shield!r}")
    if agent:  # a grid2op agent: loaded once here, to fail early
        if checkpoint is not None:
            raise UnknownControllerError(f"controller {name!r} is a grid2op agent: it takes "
                                         "no checkpoint")
        from hierzoo.planners.external import AgentPlanner, AgentSpecError  # no torch

        spec = planner[len(AGENT_PREFIX):]
        try:
            AgentPlanner(spec)
        except AgentSpecError as exc:
            raise UnknownControllerError(str(exc)) from None
        return ControllerSpec(name, planner, shield, "flat", factory=functools.partial(
            _make, "hierzoo.planners.external:AgentPlanner", spec))
    entry = REGISTRY[planner]
    if not entry.learned:
        if checkpoint is not None:
            raise UnknownControllerError(f"controller {name!r} is scripted: it takes no "
                                         "checkpoint (the learned ones: "
                                         f"{', '.join(e.name for e in available() if e.learned)})")
        return ControllerSpec(name, planner, shield, entry.mode, factory=entry.factory)
    from hierzoo.planners.policy import CheckpointError, checkpoint_file, load_checkpoint

    path = (checkpoint_file(checkpoint) if checkpoint is not None
            else CHECKPOINT_DIR / entry.checkpoint)
    if entry.factory is load_planner:  # a policy checkpoint: its layout must be the entry's
        mode = load_checkpoint(path).get("mode", entry.mode)
        if mode != entry.mode:
            raise CheckpointError(f"checkpoint {path} holds a {mode} policy, controller "
                                  f"{name!r} needs a {entry.mode} one")
    entry.factory(path)  # the weights must fit the network too: one clear error, up front
    return ControllerSpec(name, planner, shield, entry.mode, str(Path(path).resolve()),
                          factory=entry.factory)
