"""eval/cost_survival.py: one point per controller (flows a step, episodes survived), drawn."""

from __future__ import annotations

import json

import pytest
from conftest import load_script

cost_survival = load_script("eval/cost_survival.py")


def _run(path, controller, survived, flows):
    """An eval/evaluate.py JSON file: one 10-step stress_wide record per entry of ``survived``."""
    recs = [{"controller": controller, "scenario": "stress_wide", "episode": i, "steps": 10,
             "simulations": flows * 10, "survived": s} for i, s in enumerate(survived)]
    path.write_text(json.dumps({"records": recs + [{**recs[0], "scenario": "stress"}]}))
    return str(path)


def test_each_controller_is_a_point_and_a_label_renames_a_run(tmp_path, capsys):
    a = _run(tmp_path / "a.json", "expert", [True, False, True, True], 2)
    b = _run(tmp_path / "b.json", "hier+safer", [True, True, True, False], 17)
    out = tmp_path / "fig" / "cost.png"
    assert cost_survival.main([a, f"{b}=hier+safer+search", "--out", str(out),
                               "--max-flows", "3", "--min-survival", "3"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert "expert: 3/4, 2.00 flows a step" in printed
    assert "hier+safer+search: 3/4, 17.00 flows a step" in printed
    assert cost_survival.points([a], "stress") == {"expert": (2.0, 1, 1)}
    assert cost_survival.main([a, b, "--out", str(out), "--only", "expert",
                               "--highlight", "expert"]) == 0
    assert "hier+safer" not in capsys.readouterr().out


def test_bad_input_is_one_clear_error(tmp_path, capsys):
    a = _run(tmp_path / "a.json", "expert", [True], 2)
    for argv, problem in (([str(tmp_path / "none.json")], "no such records file"),
                          ([a, "--scenario", "icaps"], "no run holds a record of scenario"),
                          ([f"{a}=x", "--scenario", "nominal"], "0 controllers play nominal"),
                          ([a, "--only", "optim"], "no point is named optim; the points: expert")):
        with pytest.raises(SystemExit):
            cost_survival.main([*argv, "--out", str(tmp_path / "x.png")])
        assert problem in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_labels_of_points_at_the_same_place_do_not_overlap():
    """expert and a variant with its very survival and cost: the second label moves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.set(xscale="log", xlim=(0.005, 100), ylim=(20, 90))
    labels = [ax.annotate(text, (2.14, 63), textcoords="offset points", xytext=(6, 5))
              for text in ("expert", "hier_forecast.pt key, no look-ahead", "a third")]
    cost_survival.untangle(fig, labels)
    boxes = [a.get_window_extent(fig.canvas.get_renderer()) for a in labels]
    plt.close(fig)
    assert not any(boxes[i].overlaps(boxes[j]) for i in range(3) for j in range(i + 1, 3))
