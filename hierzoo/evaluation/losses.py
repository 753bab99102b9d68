"""RESULTS.md's account of the lost ``stress_wide`` episodes: where each controller's die.

Which lost cases die by step 3 whatever is done (nothing can save them) and which die
later (a sequence of moves might). Every sentence is computed from the records.
"""

from __future__ import annotations

import statistics
from typing import Any

SCENARIO = "stress_wide"
#: A loss at or before this step is one that nothing tried so far could have prevented.
EARLY_STEP = 3
#: The controllers whose every cell the table shows (the counts cover all of them).
TABLE_CONTROLLERS = ("hier+safer", "expert", "optim", "teacher", "donothing+projection")
#: How a cell marks the way an episode ended; a thermal cascade is the unmarked case.
MODE_MARKS = {"overload": "", "infeasible": " inf", "other": " other", "error": " error"}
#: What makes two records the same episode: the case, its seed and its length.
IDENTITY = ("episode", "seed", "chronic", "start", "outage_line", "case_id", "max_steps")
NEEDED = (*IDENTITY, "steps", "survived", "failure_mode")

Records = list[dict[str, Any]]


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


def _loss_table(rows: list[int], shown: list[str], by: dict[str, dict[int, dict[str, Any]]],
                longest: dict[int, int] | None, case: dict[int, str]) -> str:
    """One row per episode of ``rows``: its cells under ``shown``, then the longest any of
    the run's controllers lasts (``longest``: episodes all of them lose) or how many of them
    lose it."""
    k = len(by)
    head = ["ep", "case", *(f"`{c}`" for c in shown), f"best of {k}" if longest else "lost by"]
    text = "| " + " | ".join(head) + " |\n" + "|---" * len(head) + "|\n"
    for e in rows:
        cells = [str(e), f"`{case[e]}`", *(_cell(by[c][e]) for c in shown),
                 str(longest[e]) if longest else
                 f"{sum(not recs[e]['survived'] for recs in by.values())}/{k}"]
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


def losses_markdown(played: dict[str, Records]) -> str:
    """The section: the union and its losses, a table of the episodes
    every controller loses (by when the best of them dies) and one of those some save, then
    the losses by step 3 and later per controller."""
    by = {c: {r["episode"]: r for r in played[c]} for c in sorted(played)}
    episodes = sorted(next(iter(by.values())))
    first = next(iter(by.values()))
    case = {e: first[e]["case_id"] or str(e) for e in episodes}
    union = {e for e in episodes if any(recs[e]["survived"] for recs in by.values())}
    lost = [e for e in episodes if not all(recs[e]["survived"] for recs in by.values())]
    longest = {e: max(recs[e]["steps"] for recs in by.values()) for e in episodes}
    text = _union_text(played, union, lost, longest)
    saved_by_some = [e for e in episodes if e in union and e in lost]
    hopeless = sorted((e for e in episodes if e not in union), key=lambda e: (longest[e], e))
    if not hopeless and not saved_by_some:
        return text + "No controller loses an episode: there is no table of losses.\n"
    shown = [c for c in TABLE_CONTROLLERS if c in by] or list(by)[:len(TABLE_CONTROLLERS)]
    k = len(by)
    text += (f"Each cell is the step the episode ended at (✓: it lasts its "
             f"{first[episodes[0]]['max_steps']} steps), by a thermal cascade unless marked "
             "(`inf`: the power flow or dispatch failed; `other`; `error`: the planner "
             "raised). A case reads chronic@start/locked lines.\n\n")
    if hopeless:
        text += (f"**Lost by every controller** ({len(hopeless)}), by *best of {k}*, the "
                 "longest any of them lasts:\n\n"
                 + _loss_table(hopeless, shown, by, longest, case) + "\n")
    if saved_by_some:
        text += (f"**Saved by some, lost by others** ({len(saved_by_some)}), with *lost by*, how "
                 f"many of the run's {k} controllers lose it:\n\n"
                 + _loss_table(saved_by_some, shown, by, None, case) + "\n")
    text += (f"Losses per controller, by step {EARLY_STEP} and later:\n\n"
             f"| controller | survives | lost | by step {EARLY_STEP} | later | later: steps |\n"
             "|---|---|---|---|---|---|\n")
    order = sorted(by, key=lambda c: (-sum(r["survived"] for r in played[c]), c))
    return text + "".join(_count_row(f"`{c}`", played[c]) for c in order)
