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
from hierzoo.planners.policy import RowPolicy, save_checkpoint

REPO = Path(__file__).resolve().parents[1]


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


@pytest.mark.slow  # the paper and bench runs take minutes: the whole suite, not the edit loop
def test_paper_quick_writes_six_tables_figures_and_json(quick_run):
    out, md, readme, _ = quick_run
    head = readme.read_text()
    assert "old" not in head and "`hier+simulate`" in head and head.endswith("rest\n")
    tables = (out / "tables.md").read_text()
    for number in ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "XI", "XVII"):
        assert f"### Table {number}:" in tables
    doc = json.loads((out / "paper.json").read_text())
    assert set(doc["summaries"]) == {"nominal", "stress", "unseen", "icaps", "idf", "stress_wide",
                                     "idf_stress"}
    assert "*donothing* (baseline)" not in tables.split("### Table XI:")[1]  # XI has none
    assert "### Table X:" in tables and "`hier+simulate@4`" in tables and "`expert@2`" in tables
    assert {r["planners"] for r in doc["records"]["idf"]["hier+simulate@4"]} == {4}
    assert {"hier+simulate", "expert", "donothing"} <= set(doc["summaries"]["stress"])
    for scen in doc["summaries"]:
        assert (out / f"survival_{scen}.png").stat().st_size > 1000
        assert (md.parent / "figures" / f"survival_{scen}.png").exists()
    text = md.read_text()
    assert "--quick" in text and "## Reading" in text and "Table VI" in text
    assert "wall ms/step" in text and "wall ms/step" not in tables  # tables.md replays
    # 16: Table XIII's hier+simulate and expert+simulate are Table XI's, played once
    assert "## Where the lost `stress_wide` episodes die\n\n16 controllers play the 1" in text
    claims, by_table = text.split("## Reading")[1].split("## Tables")[0].split("**Table by table.**")
    assert "**The paper's claims.**" in claims and "Table II: hierarchical + shield" in claims
    sentences = [line for line in by_table.splitlines() if line.startswith("- Table ")]
    assert [line.split(" (")[0][8:] for line in sentences] == [
        "I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X", "XI", "XII", "XIII", "XIV",
        "XV", "XVI", "XVII"]  # one sentence per table, in table order
    assert "- Table X (idf): zonal planners change" in by_table
    assert "- Table XII (stress): `hier+safer` survives" in by_table
    assert "`donothing+projection`" in sentences[11]
    assert sentences[10].startswith("- Table XI (stress_wide): ") and "`simulate`" in sentences[10]


@pytest.mark.slow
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


#: Episodes the killed run lacks: every 6th of the whole run's, some of each scenario.
EVERY = 6


@pytest.mark.slow
def test_a_killed_paper_run_resumes_to_the_uninterrupted_tables(quick_run, tmp_path):
    """SIGKILL a real ``--quick --resume`` run once it has added 3 episodes to its journal,
    ``--resume`` it again: the uninterrupted run's paper.json (wall times and the command's
    --out aside) and tables.md. Its journal starts as the whole run's less every 6th
    episode (a run killed before): it replays a sixth of the run, not the whole run twice."""
    whole, _, _, ckpt = quick_run
    cut, common = tmp_path / "cut", ["--quick", "--checkpoints", str(ckpt), "--resume"]
    head, *records = (whole / "paper.journal.jsonl").read_text().splitlines()
    kept = [r for i, r in enumerate(records) if i % EVERY]
    journal = cut / "paper.journal.jsonl"
    cut.mkdir()
    journal.write_text("\n".join([head, *kept]) + "\n")
    proc = subprocess.Popen([sys.executable, "eval/paper.py", *common, "--out", str(cut)],
                            cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    while proc.poll() is None and time.monotonic() < deadline and (
            len(journal.read_text().splitlines()) < 1 + len(kept) + 3):
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)  # the driver; its workers see their pipes close and exit
    proc.wait()
    added = len(journal.read_text().splitlines()) - 1 - len(kept)
    assert 3 <= added < len(records) - len(kept), added
    assert not (cut / "paper.json").exists()
    assert paper.main([*common, "--out", str(cut)]) == 0
    a, b = (json.loads((d / "paper.json").read_text()) for d in (whole, cut))
    assert (a["resumed"], b["resumed"]) == (0, len(kept) + added)  # said in RESULTS.md's run line
    assert without_wall({**a, "command": None, "resumed": None}) == without_wall(
        {**b, "command": None, "resumed": None})
    assert (whole / "tables.md").read_text() == (cut / "tables.md").read_text()


def test_paper_refuses_a_missing_checkpoint(tmp_path, capsys):
    assert paper.main(["--quick", "--out", str(tmp_path), "--checkpoints",
                       str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


#: One ratio of each kind the bench measures (``--only``), in the order it measures them (the
#: evaluation kind cold only: its warm form is the same function after a warm-up; training
#: by PPO's rollout only: imitation's row reads its script's progress.csv the same way).
BENCH_KINDS = ["aec_none_donothing_no_observe_vs_bare",
               "screen_simulate_vs_batched_l2rpn_case14_sandbox",
               "evaluation_2_workers_vs_1_cold",
               "training_flat_rollout_steps_per_s_vs_bare",
               "aec_simulate_hier_checkpoint_batched_vs_bare",
               "aec_n1_vs_simulate_random_hierarchical_l2rpn_case14_sandbox",
               "aec_expert_areas_vs_1_planner_wall_l2rpn_idf_2023"]


@pytest.mark.slow
def test_bench_measures_each_kind_of_ratio_as_a_over_b(tmp_path, monkeypatch):
    """The quick bench on one ratio of each kind, one alternation each: it measures only
    the named ratios, each is then exactly its A over B (B over A for the throughputs,
    ``_per_s_``), the table shows what the JSON holds, and what is timed inside a side
    (grid2op's step, PPO's rollout) is less than that side."""
    monkeypatch.setenv("PYTHONPATH", str(REPO))  # its training scripts import this checkout
    out, md = tmp_path / "bench.json", tmp_path / "bench.md"
    assert bench.main(["--quick", "--repeats", "1", "--only", *BENCH_KINDS,
                       "--out", str(out), "--md", str(md)]) == 0
    doc = json.loads(out.read_text())
    ratios, table = doc["ratios"], md.read_text()
    assert list(ratios) == BENCH_KINDS and doc["quick"] and doc["cpu_count"] >= 1
    for name, r in ratios.items():
        assert r["repeats"] == 1 and r["a_ms"] > 0 and r["b_ms"] > 0, name
        a_over_b = r["a_ms"] / r["b_ms"]
        assert r["ratio"] == pytest.approx(1 / a_over_b if "_per_s_" in name else a_over_b,
                                           rel=1e-9), name
        row = next(line for line in table.splitlines() if line.startswith(f"| `{name}` |"))
        assert f"| {r['ratio']:.2f}" in row and f"| {r['goal']} |" in row, row
        if name.startswith("aec_"):  # grid2op's step timed inside A
            assert 0 < r["grid_step_ms"] < r["a_ms"], name
    train = ratios["training_flat_rollout_steps_per_s_vs_bare"]  # rollout: the goal's ratio
    assert train["a_ms"] <= train["overall_a_ms"]  # the rollout is part of the whole run
    assert train["overall_ratio"] == pytest.approx(train["b_ms"] / train["overall_a_ms"],
                                                   rel=1e-9)
    n1 = ratios["aec_n1_vs_simulate_random_hierarchical_l2rpn_case14_sandbox"]
    assert n1["a_shield_ms"] > 0 and n1["b_shield_ms"] > 0  # both shields' checks timed


def test_bench_refuses_an_only_that_names_no_ratio(tmp_path, capsys):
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
