"""eval/compare_runs.py: two runs agree record for record (or row for row), clocks aside."""

from __future__ import annotations

import json

from conftest import load_script

compare_runs = load_script("eval/compare_runs.py")


def _journal(path, records):
    path.write_text("\n".join(json.dumps(r) for r in [{"journal": "hierzoo-journal/1"},
                                                        *records]) + "\n")
    return path


def _record(episode, steps, wall_s):
    return {"controller": "expert", "scenario": "stress", "episode": episode, "steps": steps,
            "max_rho": 1.1, "wall_s": wall_s, "retries": 0, "timeouts": 0}


def test_runs_that_differ_only_in_their_clocks_agree(tmp_path, capsys):
    old = _journal(tmp_path / "old.jsonl", [_record(0, 200, 1.0), _record(1, 50, 2.0)])
    paper = tmp_path / "paper.json"  # the same episodes as paper.json, played slower
    paper.write_text(json.dumps({"records": {"stress": {"expert": [
        {**_record(0, 200, 9.0), "retries": 1}, _record(1, 50, 7.0), _record(2, 9, 1.0)]}}}))
    assert compare_runs.main([str(old), str(paper)]) == 0
    assert "2 episodes in both runs; 0 differ" in capsys.readouterr().out


def test_a_killed_runs_journal_is_read_without_its_cut_line(tmp_path, capsys):
    old = _journal(tmp_path / "old.jsonl", [_record(0, 200, 1.0), _record(1, 50, 2.0)])
    killed = _journal(tmp_path / "killed.jsonl", [_record(0, 200, 3.0)])
    killed.write_text(killed.read_text() + '{"controller": "expert", "scen')  # the kill
    assert compare_runs.main([str(old), str(killed)]) == 0
    assert "1 episodes in both runs; 0 differ" in capsys.readouterr().out


def test_a_changed_field_is_named(tmp_path, capsys):
    old = _journal(tmp_path / "old.jsonl", [_record(0, 200, 1.0)])
    new = _journal(tmp_path / "new.jsonl", [_record(0, 199, 1.0)])
    assert compare_runs.main([str(old), str(new)]) == 1
    assert "('expert', 'stress', 0): steps 200 -> 199" in capsys.readouterr().out


def test_tables_agree_when_only_their_times_differ(tmp_path):
    head = "| row | survival | wall ms/step |\n|---|---|---|\n"
    old, new, worse = (tmp_path / f"{n}.md" for n in ("old", "new", "worse"))
    old.write_text(head + "| `expert` | 16/20 | 19 |\n")
    new.write_text("Run: slower.\n\n" + head + "| `expert` | 16/20 | 1311 |\n")
    worse.write_text(head + "| `expert` | 15/20 | 19 |\n")
    assert compare_runs.main([str(old), str(new)]) == 0
    assert compare_runs.main([str(old), str(worse)]) == 1


def test_a_file_without_records_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert compare_runs.main([str(bad), str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds no records" in err[0]


def test_rows_a_run_did_not_play_are_told_apart_from_rows_that_differ(tmp_path, capsys):
    """A run of fewer tables once read as 158 differing rows, and a long list was cut silently."""
    head = "| scenario | row | survival |\n|---|---|---|\n"
    full, part, many = (tmp_path / f"{n}.md" for n in ("full", "part", "many"))
    full.write_text(head + "| stress | `expert` | 16/20 |\n| stress | `donothing` | 8/20 |\n")
    part.write_text(head + "| stress | `expert` | 16/20 |\n")
    assert compare_runs.main([str(full), str(part)]) == 1
    out = capsys.readouterr().out
    assert "1 table rows in both; 0 differ; 1 rows of" in out and "not in" in out
    rows = [f"| stress | `c{i}` | {i}/20 |\n" for i in range(25)]
    full.write_text(head + "".join(rows))
    many.write_text(head + "".join(r.replace("/20", "/21") for r in rows))
    assert compare_runs.main([str(full), str(many)]) == 1
    out = capsys.readouterr().out
    assert "25 table rows in both; 25 differ" in out and "... and 5 more" in out


def test_tables_that_share_a_header_are_told_apart_by_their_heading(tmp_path, capsys):
    """Tables VIII, IX and XI share a header: a run of VIII and IX once read as 16 differing
    rows of all three."""
    head = "| scenario | row | survival |\n|---|---|---|\n"
    table = {t: f"### Table {t}\n\n{head}| s | `expert` | {n}/20 |\n" for t, n in (("A", 16), ("B", 20))}
    full, part = tmp_path / "full.md", tmp_path / "part.md"
    full.write_text(table["A"] + "\n" + table["B"])
    part.write_text(table["B"])
    assert compare_runs.main([str(full), str(part)]) == 1
    assert "1 table rows in both; 0 differ; 1 rows of" in capsys.readouterr().out
