"""RESULTS.md's account of the lost stress_wide episodes, on small synthetic records (no
episode played): the table, the losses by step 3 and later, the union."""

from __future__ import annotations

from hierzoo.evaluation.losses import losses_markdown
from hierzoo.evaluation.results_doc import results_markdown

#: Per controller, the step each of episodes 0-5 ends at (None: it survives its 200 steps).
ENDS = {
    "hier+safer": (None, None, None, 3, 40, 2),
    "expert": (None, None, 120, 3, 30, None),
    "donothing+simulate": (None, 1, 1, 2, 5, 3),
}


def _records(controller: str, ends: tuple[int | None, ...], seed_shift: int = 0) -> list[dict]:
    return [{"controller": controller, "scenario": "stress_wide", "episode": e,
             "seed": e + seed_shift, "chronic": "0000", "start": 9, "outage_line": e,
             "case_id": f"0000@9/L{e}", "max_steps": 200, "steps": 200 if end is None else end,
             "survived": end is None,
             "failure_mode": "time_limit" if end is None else
             ("infeasible" if (controller, e) == ("hier+safer", 5) else "overload")}
            for e, end in enumerate(ends)]


PLAYED = {c: _records(c, ends) for c, ends in ENDS.items()}


def test_the_tables_have_a_row_per_episode_somebody_loses_and_the_failure_step_in_each_cell():
    text = losses_markdown(PLAYED)
    every, some = text.split("**Lost by every controller** (2)")[1].split("**Saved by some")
    assert [line for line in every.splitlines() if line.startswith("| ")] == [
        "| ep | case | `hier+safer` | `expert` | best of 3 |",
        "| 3 | `0000@9/L3` | 3 | 3 | 3 |",  # by when the best of the run dies
        "| 4 | `0000@9/L4` | 40 | 30 | 40 |",
    ]  # hier+safer and expert are shown; donothing+simulate counts in "lost by" and below
    assert [line for line in some.split("Losses per controller")[0].splitlines()
            if line.startswith("| ")][1:] == [
        "| 1 | `0000@9/L1` | ✓ | ✓ | 1/3 |",
        "| 2 | `0000@9/L2` | ✓ | 120 | 2/3 |",
        "| 5 | `0000@9/L5` | 2 inf | ✓ | 2/3 |",
    ]


def test_losses_are_counted_by_step_3_and_later_and_the_union_is_stated():
    text = losses_markdown(PLAYED)
    assert text.startswith("3 controllers play the 6 `stress_wide` episodes. 5 are lost by at "
                           "least one. The union of their survivals is 4/6; the best alone "
                           "survives 3 (`expert` and `hier+safer`). The union loses 2: 1 die by "
                           "step 3 under every controller, 1 outlast step 3 under at least one "
                           "(the longest to step 40).")
    counts = text.split("Losses per controller")[1]
    assert "| `expert` | 3/6 | 3 | 1 | 2 | 30–120 (median 75) |" in counts
    assert "| `hier+safer` | 3/6 | 3 | 2 | 1 | 40 |" in counts
    assert "| `donothing+simulate` | 1/6 | 5 | 4 | 1 | 5 |" in counts
    assert counts.index("`expert`") < counts.index("`hier+safer`") < counts.index("donothing")


def test_results_md_carries_the_section(tmp_path):
    doc = {"quick": False, "wall_s": 1.0, "workers": 1, "figures": [], "tables": [],
           "seeds": {"base": 0, "rule": "episode seed = base * 1000 + episode index"},
           "versions": dict.fromkeys(("git", "grid2op", "lightsim2grid", "pettingzoo",
                                      "torch", "python"), "x"),
           "summaries": {"stress_wide": {}}, "records": {"stress_wide": PLAYED}}
    text = results_markdown(doc, "", tmp_path, tmp_path / "RESULTS.md")
    assert f"--results-md {tmp_path / 'RESULTS.md'}` at commit" in text
    section = text.split("## Where the lost `stress_wide` episodes die\n\n")[1]
    assert section.startswith("3 controllers play the 6")
    assert "| `hier+safer` | 3/6 | 3 | 2 | 1 | 40 |" in section.split("## Tables")[0]
