"""The paper reproduction and the benchmark, end to end in their quick forms."""

from __future__ import annotations

import json

import torch

from eval import bench, paper
from hierzoo.policy import RowPolicy, save_checkpoint


def _checkpoints(folder):
    torch.manual_seed(0)
    for name, mode in (("flat", "flat"), ("hier", "hierarchical")):
        net = RowPolicy(hidden=16)
        save_checkpoint(folder / f"{name}.pt", {"model": net.state_dict(),
                                                "config": net.config(), "mode": mode})
    return folder


def test_paper_quick_writes_six_tables_figures_and_json(tmp_path):
    ckpt = _checkpoints(tmp_path / "ck")
    out, md = tmp_path / "paper", tmp_path / "docs" / "RESULTS.md"
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- headline:start -->\nold\n<!-- headline:end -->\nrest\n")
    assert paper.main(["--quick", "--out", str(out), "--checkpoints", str(ckpt),
                       "--results-md", str(md), "--readme", str(readme)]) == 0
    head = readme.read_text()
    assert "old" not in head and "`hier+shield`" in head and head.endswith("rest\n")
    tables = (out / "tables.md").read_text()
    for number in ("I", "II", "III", "IV", "V", "VI"):
        assert f"### Table {number}:" in tables
    doc = json.loads((out / "paper.json").read_text())
    assert set(doc["summaries"]) == {"nominal", "stress", "unseen", "icaps"}
    assert {"hier+shield", "expert", "donothing"} <= set(doc["summaries"]["stress"])
    for scen in doc["summaries"]:
        assert (out / f"survival_{scen}.png").stat().st_size > 1000
        assert (md.parent / "figures" / f"survival_{scen}.png").exists()
    text = md.read_text()
    assert "--quick" in text and "## Reading" in text and "Table VI" in text


def test_paper_refuses_a_missing_checkpoint(tmp_path, capsys):
    assert paper.main(["--quick", "--out", str(tmp_path), "--checkpoints",
                       str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_bench_quick_runs_and_writes_ratios(tmp_path):
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--out", str(out)]) == 0
    ratios = json.loads(out.read_text())["ratios"]
    assert {"aec_none_donothing_vs_bare", "screen_simulate_vs_batched_l2rpn_icaps_2021",
            "evaluation_2_workers_vs_1"} <= set(ratios)
    assert all(r["ratio"] > 0 for r in ratios.values())
    for mode in ("flat", "hierarchical"):  # rollout alone is the goal's ratio, overall beside
        assert ratios[f"training_{mode}_rollout_steps_per_s_vs_bare"]["overall_ratio"] > 0
