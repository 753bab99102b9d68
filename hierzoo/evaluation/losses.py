"""RESULTS.md's account of the lost ``stress_wide`` episodes: where each controller's die.

Issue 23 asks which lost cases die by step 3 whatever is done (nothing can save them) and
which die later (a sequence of moves might), and what a teacher too costly for the paper's
run (``foresight``, its committed results read as an optional input) saves beyond the
union of the run's controllers. Every sentence is computed from the records.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hierzoo.evaluation.scenarios import get_scenario

SCENARIO = "stress_wide"
#: A loss at or before this step is one that nothing tried so far could have prevented.
EARLY_STEP = 3
#: The controllers whose every cell the table shows (the counts cover all of them).
TABLE_CONTROLLERS = ("hier+safer", "expert", "optim", "teacher_dp", "donothing+projection")
#: How a cell marks the way an episode ended; a thermal cascade is the unmarked case.
MODE_MARKS = {"overload": "", "infeasible": " inf", "other": " other", "error": " error"}
#: What makes two records the same episode: the case, its seed and its length.
IDENTITY = ("episode", "seed", "chronic", "start", "outage_line", "case_id", "max_steps")
NEEDED = (*IDENTITY, "steps", "survived", "failure_mode")

Records = list[dict[str, Any]]


class TeacherError(ValueError):
    """A teacher file that is not a full, matching ``stress_wide`` run (one line, exit 2)."""


@dataclass(frozen=True)
class Teacher:
    """A controller's committed ``eval/evaluate.py`` results, read beside the run's."""

    name: str
    commit: str
    path: str
    records: Records


def load_teacher(path: Path, scenario: str = SCENARIO) -> Teacher:
    """The teacher's records from an ``eval/evaluate.py`` results JSON of every episode of
    ``scenario``; a foreign or truncated file is refused with the way out."""
    where = f"--teacher {path}"
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as exc:
        raise TeacherError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise TeacherError(f"{where}: not JSON ({exc}): a truncated file? give a complete "
                           "eval/evaluate.py results JSON") from None
    if not isinstance(doc, dict) or not {"controller", "scenario", "records"} <= set(doc):
        raise TeacherError(f"{where}: not an eval/evaluate.py results file (it needs "
                           "'controller', 'scenario' and 'records')")
    played, records = doc["scenario"].get("name"), doc["records"]
    if played != scenario:
        raise TeacherError(f"{where}: it plays {played!r}, not {scenario!r}: give the "
                           f"teacher's {scenario} results")
    expected = doc["scenario"].get("episodes")
    if [r.get("episode") for r in records] != list(range(expected or 0)):
        raise TeacherError(f"{where}: {len(records)} records, not episodes 0..{expected} of "
                           f"{scenario} in order: a truncated run? finish it with "
                           "eval/evaluate.py --resume")
    for r in records:
        if missing := [k for k in NEEDED if k not in r]:
            raise TeacherError(f"{where}: episode {r['episode']} lacks {', '.join(missing)}")
    return Teacher(doc["controller"].get("name", "teacher"), doc.get("versions", {}).get(
        "git", "?"), str(path), records)


def planned_episodes(scenario: str, seeds_and_steps: Iterable[tuple[int, int, int]]) -> Records:
    """The identity of the episodes a run will play: (episode, seed, max steps) each."""
    episodes = get_scenario(scenario).episodes
    return [{"episode": i, "seed": seed, "chronic": episodes[i].chronic,
             "start": episodes[i].start, "outage_line": episodes[i].outage_line,
             "case_id": episodes[i].case_id, "max_steps": steps}
            for i, seed, steps in seeds_and_steps]


def check_same_episodes(teacher: Teacher, played: Records) -> None:
    """Refuse a teacher whose episodes are not the run's (another seed, case or length)."""
    ours = {r["episode"]: tuple(r[k] for k in IDENTITY) for r in played}
    theirs = {r["episode"]: tuple(r[k] for k in IDENTITY) for r in teacher.records}
    if set(ours) != set(theirs):
        raise TeacherError(f"--teacher {teacher.path}: {len(theirs)} episodes, the run "
                           f"{len(ours)}: play the run on every {SCENARIO} episode")
    for ep in sorted(ours):
        if ours[ep] != theirs[ep]:
            diff = ", ".join(f"{k} {a!r} there, {b!r} here" for k, a, b
                             in zip(IDENTITY, theirs[ep], ours[ep], strict=True) if a != b)
            raise TeacherError(f"--teacher {teacher.path}: episode {ep} is another episode "
                               f"({diff}): play both with the same seeds and length")


# ----- the section -----------------------------------------------------------------------------
def _cell(r: dict[str, Any]) -> str:
    if r["survived"]:
        return "✓"
    return f"{r['steps']}{MODE_MARKS.get(r['failure_mode'], ' ' + r['failure_mode'])}"


def _and(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _ids(episodes: list[int], case: dict[int, str]) -> str:
    return ", ".join(f"`{case[e]}`" for e in episodes)


def _count_row(name: str, recs: Records) -> str:
    lost = [r["steps"] for r in recs if not r["survived"]]
    later = sorted(s for s in lost if s > EARLY_STEP)
    spread = ("–" if not later else str(later[0]) if len(later) == 1
              else f"{later[0]}–{later[-1]} (median {statistics.median(later):g})")
    return (f"| {name} | {len(recs) - len(lost)}/{len(recs)} | {len(lost)} | "
            f"{len(lost) - len(later)} | {len(later)} | {spread} |\n")


def _split(episodes: list[int], step: dict[int, int], case: dict[int, str],
           lead: str = "") -> str:
    """``episodes`` as "N by step 3 (ids), M later (ids)", by ``step`` of each."""
    early = [e for e in episodes if step[e] <= EARLY_STEP]
    late = [e for e in episodes if e not in early]
    return (f"{lead}{len(early)} by step {EARLY_STEP}"
            + (f" ({_ids(early, case)})" if early else "")
            + f", {lead}{len(late)} later" + (f" ({_ids(late, case)})" if late else ""))


def _teacher_text(teacher: Teacher, by_ep: dict[int, dict[str, Any]], union: set[int],
                  longest: dict[int, int], case: dict[int, str]) -> str:
    """What the teacher saves beyond the union (split by when the union's best dies), what
    it loses with it, and what it loses that the union saves."""
    lost_by_union = sorted(set(by_ep) - union)
    saves = [e for e in lost_by_union if by_ep[e]["survived"]]
    too = [e for e in lost_by_union if not by_ep[e]["survived"]]
    worse = sorted(e for e in union if not by_ep[e]["survived"])
    survived = sum(r["survived"] for r in by_ep.values())
    text = (f"The teacher `{teacher.name}` (not in this run: its committed results, "
            f"`{teacher.path}`, played at `{teacher.commit}` on the same episodes and seeds) "
            f"survives {survived}/{len(by_ep)}. ")
    if not lost_by_union:
        return text + "The union loses no episode for it to save.\n"
    text += f"Of the {len(lost_by_union)} episodes the union loses, it saves {len(saves)}"
    text += (f"; the union dies {_split(saves, longest, case, 'in ')}. " if saves
             else ". ")
    if too:
        teacher_step = {e: by_ep[e]["steps"] for e in too}
        text += f"It loses {len(too)} of them too, {_split(too, teacher_step, case)}. "
    text += (f"It loses {len(worse)} that the union saves"
             + (f": {_ids(worse, case)}." if worse else "."))
    return text + "\n"


def _loss_table(rows: list[int], shown: list[str], by: dict[str, dict[int, dict[str, Any]]],
                teacher: tuple[str, dict[int, dict[str, Any]]] | None,
                longest: dict[int, int] | None, case: dict[int, str]) -> str:
    """One row per episode of ``rows``: its cells under ``shown``, then the longest any of
    the run's controllers lasts (``longest``: episodes all of them lose) or how many of them
    lose it, then the teacher's cell."""
    k = len(by)
    head = ["ep", "case", *(f"`{c}`" for c in shown), f"best of {k}" if longest else "lost by",
            *([f"`{teacher[0]}` (teacher)"] if teacher else [])]
    text = "| " + " | ".join(head) + " |\n" + "|---" * len(head) + "|\n"
    for e in rows:
        cells = [str(e), f"`{case[e]}`", *(_cell(by[c][e]) for c in shown),
                 str(longest[e]) if longest else
                 f"{sum(not recs[e]['survived'] for recs in by.values())}/{k}",
                 *([_cell(teacher[1][e])] if teacher else [])]
        text += "| " + " | ".join(cells) + " |\n"
    return text


def _union_text(played: dict[str, Records], union: set[int], lost: list[int],
                longest: dict[int, int]) -> str:
    """How many controllers, how many episodes someone loses, the union and its losses."""
    survived = {c: sum(r["survived"] for r in recs) for c, recs in played.items()}
    best = max(survived.values())
    names = [f"`{c}`" for c in sorted(played) if survived[c] == best]
    if len(names) > 3:  # a tie of many: name a few
        names = [*names[:3], f"{len(names) - 3} more"]
    n = len(longest)
    hopeless = [e for e in longest if e not in union]
    early = [e for e in hopeless if longest[e] <= EARLY_STEP]
    text = (f"{len(played)} controllers play the {n} `{SCENARIO}` episodes. {len(lost)} are "
            f"lost by at least one. The union of their survivals is {len(union)}/{n}; the best "
            f"alone survives {best} ({_and(names)}). ")
    if not hopeless:
        return text + "The union loses none.\n\n"
    return text + (f"The union loses {len(hopeless)}: {len(early)} die by step {EARLY_STEP} "
                   f"under every controller, {len(hopeless) - len(early)} outlast step "
                   f"{EARLY_STEP} under at least one (the longest to step "
                   f"{max(longest[e] for e in hopeless)}).\n\n")


def losses_markdown(played: dict[str, Records], teacher: Teacher | None = None) -> str:
    """The section: the union and its losses, the teacher beyond it, a table of the episodes
    every controller loses (by when the best of them dies) and one of those some save, then
    the losses by step 3 and later per controller."""
    by = {c: {r["episode"]: r for r in played[c]} for c in sorted(played)}
    episodes = sorted(next(iter(by.values())))
    first = next(iter(by.values()))
    case = {e: first[e]["case_id"] or str(e) for e in episodes}
    union = {e for e in episodes if any(recs[e]["survived"] for recs in by.values())}
    lost = [e for e in episodes if not all(recs[e]["survived"] for recs in by.values())]
    longest = {e: max(recs[e]["steps"] for recs in by.values()) for e in episodes}
    if teacher:  # the sentence says "the same episodes and seeds": make sure
        check_same_episodes(teacher, list(first.values()))
    teacher_by = {r["episode"]: r for r in teacher.records} if teacher else {}
    text = _union_text(played, union, lost, longest)
    if teacher:
        text += _teacher_text(teacher, teacher_by, union, longest, case) + "\n"
    saved_by_some = [e for e in episodes if e in union and (
        e in lost or (teacher_by and not teacher_by[e]["survived"]))]
    hopeless = sorted((e for e in episodes if e not in union), key=lambda e: (longest[e], e))
    if not hopeless and not saved_by_some:
        return text + "No controller loses an episode: there is no table of losses.\n"
    shown = [c for c in TABLE_CONTROLLERS if c in by] or list(by)[:len(TABLE_CONTROLLERS)]
    k, column = len(by), (teacher.name, teacher_by) if teacher else None
    text += (f"Each cell is the step the episode ended at (✓: it lasts its "
             f"{first[episodes[0]]['max_steps']} steps), by a thermal cascade unless marked "
             "(`inf`: the power flow or dispatch failed; `other`; `error`: the planner "
             "raised). A case reads chronic@start/locked lines.\n\n")
    if hopeless:
        text += (f"**Lost by every controller** ({len(hopeless)}), by *best of {k}*, the "
                 "longest any of them lasts:\n\n"
                 + _loss_table(hopeless, shown, by, column, longest, case) + "\n")
    if saved_by_some:
        text += (f"**Saved by some, lost by others** ({len(saved_by_some)}), with *lost by*, how "
                 f"many of the run's {k} controllers lose it"
                 + (" (the teacher's losses have rows too)" if teacher else "") + ":\n\n"
                 + _loss_table(saved_by_some, shown, by, column, None, case) + "\n")
    text += (f"Losses per controller, by step {EARLY_STEP} and later:\n\n"
             f"| controller | survives | lost | by step {EARLY_STEP} | later | later: steps |\n"
             "|---|---|---|---|---|---|\n")
    order = sorted(by, key=lambda c: (-sum(r["survived"] for r in played[c]), c))
    text += "".join(_count_row(f"`{c}`", played[c]) for c in order)
    if teacher:
        text += _count_row(f"`{teacher.name}` (teacher, committed)", teacher.records)
    return text
