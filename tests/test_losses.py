"""RESULTS.md's account of the lost stress_wide episodes, on small synthetic records (no
episode played): the table, the losses by step 3 and later, the teacher beyond the union,
and the refusal of a teacher file that is foreign, truncated or of other episodes."""

from __future__ import annotations

import json

import pytest

from hierzoo.evaluation.losses import (
    TeacherError,
    check_same_episodes,
    load_teacher,
    losses_markdown,
)
from hierzoo.evaluation.results_doc import results_markdown

#: Per controller, the step each of episodes 0-5 ends at (None: it survives its 200 steps).
ENDS = {
    "hier+safer": (None, None, None, 3, 40, 2),
    "expert": (None, None, 120, 3, 30, None),
    "donothing+simulate": (None, 1, 1, 2, 5, 3),
}
TEACHER_ENDS = (None, None, None, None, 60, 3)  # saves 3, loses 4 too, loses 5 the union saves


def _records(controller: str, ends: tuple[int | None, ...], seed_shift: int = 0) -> list[dict]:
    return [{"controller": controller, "scenario": "stress_wide", "episode": e,
             "seed": e + seed_shift, "chronic": "0000", "start": 9, "outage_line": e,
             "case_id": f"0000@9/L{e}", "max_steps": 200, "steps": 200 if end is None else end,
             "survived": end is None,
             "failure_mode": "time_limit" if end is None else
             ("infeasible" if (controller, e) == ("hier+safer", 5) else "overload")}
            for e, end in enumerate(ends)]


PLAYED = {c: _records(c, ends) for c, ends in ENDS.items()}


@pytest.fixture
def teacher_file(tmp_path):
    path = tmp_path / "stress_wide.json"
    path.write_text(json.dumps({
        "controller": {"name": "foresight"}, "versions": {"git": "1f26d90"},
        "scenario": {"name": "stress_wide", "episodes": 6},
        "records": _records("foresight", TEACHER_ENDS)}))
    return path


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


def test_the_teacher_is_read_beside_the_union(teacher_file):
    teacher = load_teacher(teacher_file)
    check_same_episodes(teacher, PLAYED["expert"])
    text = losses_markdown(PLAYED, teacher)
    assert ("The teacher `foresight` (not in this run: its committed results, "
            f"`{teacher_file}`, played at `1f26d90` on the same episodes and seeds) survives "
            "4/6. Of the 2 episodes the union loses, it saves 1; the union dies in 1 by step 3 "
            "(`0000@9/L3`), in 0 later. It loses 1 of them too, 0 by step 3, 1 later "
            "(`0000@9/L4`). It loses 1 that the union saves: `0000@9/L5`.") in text
    assert "| 4 | `0000@9/L4` | 40 | 30 | 40 | 60 |" in text
    assert "| 5 | `0000@9/L5` | 2 inf | ✓ | 2/3 | 3 |" in text
    assert "| `foresight` (teacher, committed) | 4/6 | 2 | 1 | 1 | 60 |" in text


def test_results_md_carries_the_section_and_names_the_teacher(teacher_file, tmp_path):
    doc = {"quick": False, "wall_s": 1.0, "workers": 1, "figures": [], "tables": [],
           "seeds": {"base": 0, "rule": "episode seed = base * 1000 + episode index"},
           "versions": dict.fromkeys(("git", "grid2op", "lightsim2grid", "pettingzoo",
                                      "torch", "python"), "x"),
           "summaries": {"stress_wide": {}}, "records": {"stress_wide": PLAYED}}
    text = results_markdown(doc, "", tmp_path, tmp_path / "RESULTS.md",
                            load_teacher(teacher_file))
    assert f"--results-md {tmp_path / 'RESULTS.md'} --teacher {teacher_file}`" in text
    section = text.split("## Where the lost `stress_wide` episodes die\n\n")[1]
    assert section.startswith("3 controllers play the 6")
    assert "it saves 1;" in section.split("## Tables")[0]


@pytest.mark.parametrize(("content", "problem"), [
    ('{"controller": {"name": "foresight"}, "scenario": {"name": "stress_wi', "not JSON"),
    (json.dumps({"controller": {}, "scenario": {"name": "stress", "episodes": 6},
                 "records": []}), "it plays 'stress', not 'stress_wide'"),
    (json.dumps({"controller": {}, "scenario": {"name": "stress_wide", "episodes": 6},
                 "records": _records("foresight", TEACHER_ENDS)[:4]}), "a truncated run?"),
    (json.dumps([1, 2]), "not an eval/evaluate.py results file"),
])
def test_a_foreign_or_truncated_teacher_is_refused_in_one_line(tmp_path, content, problem):
    path = tmp_path / "teacher.json"
    path.write_text(content)
    with pytest.raises(TeacherError, match="^--teacher .*") as err:
        load_teacher(path)
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_a_teacher_of_other_seeds_is_refused(teacher_file):
    with pytest.raises(TeacherError, match=r"episode 0 is another episode \(seed 0 there, "
                                           r"100 here\)"):
        check_same_episodes(load_teacher(teacher_file), _records("expert", ENDS["expert"], 100))


def test_paper_rewrite_refuses_a_teacher_of_other_episodes_before_writing(tmp_path, capsys,
                                                                          teacher_file):
    from eval import paper

    run = tmp_path / "run"
    run.mkdir()
    (run / "paper.json").write_text(json.dumps({"tables": [], "records": {"stress_wide": {
        "expert": _records("expert", ENDS["expert"], seed_shift=100)}}}))
    md = tmp_path / "RESULTS.md"
    argv = ["--out", str(run), "--rewrite", "--teacher", str(teacher_file)]
    assert paper.main([*argv, "--results-md", str(md)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"paper.py: error: --teacher {teacher_file}: episode 0 is another")
    assert "\n" not in err and not md.exists() and not (run / "tables.md").exists()
    assert paper.main(argv) == 2  # nowhere to read it into
    assert "give --results-md too" in capsys.readouterr().err
