"""The paper reproduction and the benchmark, end to end in their quick forms."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import without_wall

from eval import bench, paper
from hierzoo.agents.policy import RowPolicy, save_checkpoint

REPO = Path(__file__).resolve().parents[1]
#: The paper and bench runs take minutes: the whole suite, not the edit loop.
pytestmark = pytest.mark.slow


def _checkpoints(folder):
    torch.manual_seed(0)
    for name, mode in (("flat", "flat"), ("hier", "hierarchical")):
        net = RowPolicy(hidden=16)
        save_checkpoint(folder / f"{name}.pt", {"model": net.state_dict(),
                                                "config": net.config(), "mode": mode})
    return folder


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """One whole quick reproduction: (its folder, RESULTS.md, README, checkpoints)."""
    tmp_path = tmp_path_factory.mktemp("paper")
    ckpt = _checkpoints(tmp_path / "ck")
    out, md = tmp_path / "paper", tmp_path / "docs" / "RESULTS.md"
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- headline:start -->\nold\n<!-- headline:end -->\nrest\n")
    assert paper.main(["--quick", "--out", str(out), "--checkpoints", str(ckpt),
                       "--results-md", str(md), "--readme", str(readme)]) == 0
    return out, md, readme, ckpt


def test_paper_quick_writes_six_tables_figures_and_json(quick_run):
    out, md, readme, _ = quick_run
    head = readme.read_text()
    assert "old" not in head and "`hier+shield`" in head and head.endswith("rest\n")
    tables = (out / "tables.md").read_text()
    for number in ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "XI"):
        assert f"### Table {number}:" in tables
    doc = json.loads((out / "paper.json").read_text())
    assert set(doc["summaries"]) == {"nominal", "stress", "unseen", "icaps", "idf", "stress_wide"}
    assert "*donothing* (baseline)" not in tables.split("### Table XI:")[1]  # XI has none
    assert "### Table X:" in tables and "`hier+shield@4`" in tables and "`expert@2`" in tables
    assert {r["planners"] for r in doc["records"]["idf"]["hier+shield@4"]} == {4}
    assert {"hier+shield", "expert", "donothing"} <= set(doc["summaries"]["stress"])
    for scen in doc["summaries"]:
        assert (out / f"survival_{scen}.png").stat().st_size > 1000
        assert (md.parent / "figures" / f"survival_{scen}.png").exists()
    text = md.read_text()
    assert "--quick" in text and "## Reading" in text and "Table VI" in text
    assert "wall ms/step" in text and "wall ms/step" not in tables  # tables.md replays
    claims, by_table = text.split("## Reading")[1].split("## Tables")[0].split("**Table by table.**")
    assert "**The paper's claims.**" in claims and "Table II: hierarchical + shield" in claims
    sentences = [line for line in by_table.splitlines() if line.startswith("- Table ")]
    assert [line.split(" (")[0][8:] for line in sentences] == [
        "I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X", "XI", "XII", "XIII", "XIV",
        "XV", "XVI"]  # one sentence per table, in table order
    assert "- Table X (idf): more zonal planners change" in by_table
    assert "- Table XII (stress): `hier+safer` survives" in by_table
    assert "`donothing+projection`" in sentences[11]
    assert sentences[10].startswith("- Table XI (stress_wide): ") and "`simulate`" in sentences[10]


def test_rewrite_reads_the_documents_again_from_the_records_playing_nothing(quick_run, tmp_path,
                                                                          capsys):
    import shutil

    out, md, _, _ = quick_run
    copy, again = tmp_path / "paper", tmp_path / "docs" / "RESULTS.md"
    shutil.copytree(out, copy)
    (copy / "paper.journal.jsonl").unlink()  # nothing to replay from: only paper.json is read
    (copy / "tables.md").unlink()
    assert paper.main(["--out", str(copy), "--results-md", str(again), "--rewrite"]) == 0
    assert (copy / "tables.md").read_text() == (out / "tables.md").read_text()
    head, body = again.read_text().split("\n", 3)[2], again.read_text().split("\n", 3)[3]
    assert "by `--rewrite`" in head and body == md.read_text().split("\n", 3)[3]
    doc = json.loads((copy / "paper.json").read_text())
    doc["tables"][0]["rows"].pop()
    (copy / "paper.json").write_text(json.dumps(doc))
    capsys.readouterr()
    assert paper.main(["--out", str(copy), "--rewrite"]) == 2
    err = capsys.readouterr().err
    assert "other tables than this code's" in err and err.count("\n") == 1
    (copy / "paper.json").write_text("{not json")
    assert paper.main(["--out", str(copy), "--rewrite"]) == 2
    assert "JSONDecodeError" in capsys.readouterr().err


@pytest.mark.slow
def test_a_killed_paper_run_resumes_to_the_uninterrupted_tables(quick_run, tmp_path):
    """SIGKILL a real ``--quick`` run once 10 episodes are in its journal, ``--resume`` it:
    the same paper.json (wall times and the command's --out aside) and tables.md."""
    whole, _, _, ckpt = quick_run
    cut, common = tmp_path / "cut", ["--quick", "--checkpoints", str(ckpt)]
    proc = subprocess.Popen([sys.executable, "eval/paper.py", *common, "--out", str(cut)],
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            stderr=subprocess.DEVNULL)
    journal, deadline = cut / "paper.journal.jsonl", time.monotonic() + 600
    while proc.poll() is None and time.monotonic() < deadline and (
            not journal.exists() or len(journal.read_text().splitlines()) < 11):
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)  # the driver; its workers see their pipes close and exit
    proc.wait()
    kept = len(journal.read_text().splitlines()) - 1
    assert kept >= 10 and not (cut / "paper.json").exists(), kept
    assert paper.main([*common, "--out", str(cut), "--resume"]) == 0
    a, b = (json.loads((d / "paper.json").read_text()) for d in (whole, cut))
    assert without_wall({**a, "command": None}) == without_wall({**b, "command": None})
    assert (whole / "tables.md").read_text() == (cut / "tables.md").read_text()


def test_paper_refuses_a_missing_checkpoint(tmp_path, capsys):
    assert paper.main(["--quick", "--out", str(tmp_path), "--checkpoints",
                       str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bench_quick_runs_and_writes_ratios(tmp_path):
    out, md = tmp_path / "bench.json", tmp_path / "bench.md"
    assert bench.main(["--quick", "--out", str(out), "--md", str(md)]) == 0
    ratios = json.loads(out.read_text())["ratios"]
    assert {"aec_none_donothing_vs_bare", "screen_simulate_vs_batched_l2rpn_icaps_2021",
            "evaluation_2_workers_vs_1", "evaluation_2_workers_vs_1_cold"} <= set(ratios)
    assert all(r["ratio"] > 0 for r in ratios.values())
    for mode in ("flat", "hierarchical"):  # rollout alone is the goal's ratio, overall beside
        assert ratios[f"training_{mode}_rollout_steps_per_s_vs_bare"]["overall_ratio"] > 0
        inside = ratios[f"aec_simulate_random_{mode}_batched_vs_bare"]
        assert 0 < inside["grid_step_ms"] < inside["a_ms"]  # grid2op's step timed inside A
    table = md.read_text()
    assert all(f"| `{name}` |" in table for name in ratios)


def test_bench_only_measures_the_named_ratios(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--only", "screen_simulate_vs_batched_l2rpn_case14",
                       "--out", str(out)]) == 0
    assert list(json.loads(out.read_text())["ratios"]) == [
        "screen_simulate_vs_batched_l2rpn_case14_sandbox"]
    none = tmp_path / "none.json"
    assert bench.main(["--quick", "--only", "no_such_ratio", "--out", str(none)]) == 2
    assert "names no ratio" in capsys.readouterr().err and not none.exists()


def test_bench_judges_goals_by_their_direction():
    assert bench.goal_met("<= 1.10", 1.05) and not bench.goal_met("<= 1.10", 1.2)
    assert bench.goal_met(">= 20", 25.0) and not bench.goal_met(">= 20", 7.1)
    assert bench.goal_met("(env overhead alone)", 1.3) is None


def test_bench_only_updates_its_own_section_of_the_table():
    full = "Measured by the full run.\n\n| ratio |\n|---|\n| `a` |\n"
    once = bench.with_section(full, "ray", "| `ray_row` | 1.0 |\n")
    assert once.startswith(full.rstrip("\n")) and "## `--only ray`" in once
    twice = bench.with_section(once, "ray", "| `ray_row` | 2.0 |\n")
    assert twice.count("## `--only ray`") == 1 and "2.0" in twice and "1.0" not in twice
    assert bench.with_section(twice, "zones", "| `z` |\n").count("<!-- bench --only") == 2


def test_tables_select_the_run(capsys):
    assert [t.number for t in paper.select_tables("paper")] == ["I", "II", "III", "IV", "V", "VI"]
    assert [t.number for t in paper.select_tables("II, X")] == ["II", "X"]
    plan = paper.runs(paper.select_tables("paper"))
    assert set(plan) == {"nominal", "stress", "unseen", "icaps"}  # no stress_wide, no idf
    assert "donothing+n1" not in plan["stress"] and "expert" in plan["stress"]  # baselines
    with pytest.raises(ValueError, match="no table XXII; give 'all', 'paper' or numbers"):
        paper.select_tables("II,XXII")
    assert paper.main(["--quick", "--tables", "XXII", "--out", "unused"]) == 2
    assert "no table XXII" in capsys.readouterr().err
