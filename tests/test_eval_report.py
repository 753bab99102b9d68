"""Reports: intervals, survival curves, and the tables and plots made from result files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eval import evaluate, report  # noqa: E402
from hierzoo.evaluation import report as stats  # noqa: E402


def test_mean_ci_and_wilson():
    s = stats.mean_ci([1.0, 2.0, 3.0])
    assert s["mean"] == 2.0 and s["ci95"] == pytest.approx(4.302653 * 1.0 / 3 ** 0.5, rel=1e-5)
    assert stats.mean_ci([5.0])["ci95"] is None and stats.mean_ci([None])["mean"] is None
    lo, hi = stats.wilson(0, 20)
    assert lo == 0.0 and 0.15 < hi < 0.17


def test_survival_curve_counts_the_failing_step_as_dead():
    recs = [{"survived": True, "steps": 10}, {"survived": False, "steps": 3}]
    curve = stats.survival_curve(recs, 10)
    assert curve[:3] == [1.0, 1.0, 1.0] and curve[3:] == [0.5] * 8


def test_report_from_result_files(tmp_path):
    files = []
    for ctrl in ("donothing", "expert"):
        out = tmp_path / f"{ctrl}.json"
        assert evaluate.main(["--controller", ctrl, "--scenario", "stress", "--episodes", "2",
                              "--max-steps", "25", "--out", str(out), "--quiet"]) == 0
        files.append(str(out))
    assert report.main([*files, "--out", str(tmp_path / "rep")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "| stress | donothing | 2 |" in md and "| stress | expert | 2 |" in md
    for png in ("survival_stress.png", "max_rho_stress.png"):
        data = (tmp_path / "rep" / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
        assert f"]({png})" in md
    doc = json.loads(Path(files[1]).read_text())
    assert stats.summarize(doc["records"]) == doc["summary"]


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", '{"records": []}',
                                  '{"scenario": "stress", "controller": "x", "records": []}',
                                  '{"records": {"stress": [1, 2]}}',
                                  '{"records": {"stress": {"expert": [{"steps": 3}]}}}'])
def test_report_bad_file_is_one_line(tmp_path, capsys, text):
    """JSON that is no results file was a TypeError traceback, or "KeyError: 'scenario'"."""
    bad = tmp_path / "bad.json"
    bad.write_text(text)
    assert report.main([str(bad), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("report.py: error:")
    assert str(bad) in err


def test_learning_curves_from_run_directories(tmp_path, capsys):
    head = "global_step,update,charts/episodic_return,charts/survival,charts/val_survival,charts/vetoes\n"
    for name, val in (("a", "1"), ("b", "")):  # run b logged no validation: its line is absent
        (tmp_path / name).mkdir()
        (tmp_path / name / "progress.csv").write_text(
            head + f"256,1,3.5,0.5,{val},2\n512,2,4.0,0.75,{val},1\n")
    out = tmp_path / "figs"
    assert report.main(["--curves", str(tmp_path / "a"), str(tmp_path / "b"),
                        "--out", str(out)]) == 0
    png = out / "learning_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    (tmp_path / "empty.csv").write_text(head)
    assert report.main(["--curves", str(tmp_path / "empty.csv"), "--out", str(out)]) == 2
    assert "has no rows" in capsys.readouterr().err
    assert report.main(["--curves", str(tmp_path / "nope"), "--out", str(out)]) == 2
    (tmp_path / "imitate").mkdir()  # a train/imitate.py run: one row per round
    (tmp_path / "imitate" / "progress.csv").write_text(
        "round,episodes,states,survival,mean_length,acted_frac,teacher_sims_per_step,accuracy,"
        "danger_accuracy,value_mse,wall_s\n0,4,700,0.75,150,0.03,3.0,0.96,0.40,2.3,5.1\n"
        "1,2,1000,0.5,120,0.06,2.8,0.97,0.51,2.2,3.0\n")
    assert report.main(["--curves", str(tmp_path / "imitate"), str(tmp_path / "a"),
                        "--out", str(out)]) == 0
    assert (out / "imitation_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "other.csv").write_text("step,loss\n1,2\n")
    assert report.main(["--curves", str(tmp_path / "other.csv"), "--out", str(out)]) == 2
    assert "no progress.csv of train/ppo.py or train/imitate.py" in capsys.readouterr().err


def test_paired_survival_matches_episodes_by_index():
    a = [{"episode": i, "survived": s} for i, s in enumerate([1, 1, 0, 1])]
    b = [{"episode": i, "survived": s} for i, s in enumerate([0, 1, 1, 0])][::-1]  # any order
    p = stats.paired_survival(a, b)
    assert (p["n"], p["gained"], p["lost"]) == (4, 2, 1) and p["diff"] == 0.25
    assert p["ci95"] == pytest.approx(1.959964 * (((0.75**2 * 2 + 0.25**2 + 1.25**2) / 3) / 4) ** 0.5)
    same = stats.paired_survival(a, a)
    assert same["diff"] == 0 and same["ci95"] == 0


def test_paired_metric_skips_episodes_without_a_value():
    a = [{"episode": i, "max_rho": v} for i, v in enumerate([0.9, 1.0, None, 0.8])]
    b = [{"episode": i, "max_rho": v} for i, v in enumerate([0.95, 0.9, 0.7, 0.8])]
    p = stats.paired_metric(a, b, lambda r: r["max_rho"])
    assert (p["n"], p["lower"], p["higher"]) == (3, 1, 1)  # episode 2 has no value in a
    assert p["diff"] == pytest.approx((-0.05 + 0.1 + 0.0) / 3)
