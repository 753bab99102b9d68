"""eval/flow_split.py: a forecast search's power flows split by what they paid for, read
from the records eval/evaluate.py writes."""

from __future__ import annotations

import json

import pytest
from conftest import load_script

from hierzoo.agents.controllers import CHECKPOINT_DIR
from hierzoo.evaluation.episodes import flow_fields

flow_split = load_script("eval/flow_split.py")
evaluate = load_script("eval/evaluate.py")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """hier_forecast.pt on stress_wide 0 and 1 (the first survives, the second does not)."""
    out = tmp_path_factory.mktemp("split") / "run.json"
    assert evaluate.main(["--controller", "hier+safer", "--checkpoint",
                          str(CHECKPOINT_DIR / "hier_forecast.pt"), "--scenario", "stress_wide",
                          "--episodes", "2", "--out", str(out), "--quiet"]) == 0
    return out


def test_the_parts_add_up_to_each_records_flows_and_saved_episodes_are_split_out(run, tmp_path, capsys):
    """Every record's parts sum to its flows; a reference run that lost both episodes makes
    the one this run survives (0) the saved one. The journal reads as the JSON does."""
    records = json.loads(run.read_text())["records"]
    for rec in records:
        assert sum(flow_fields(rec).values()) == rec["simulations"] > 0
        assert rec["flows_search_followed"] + rec["flows_default"] > 0
    first, second = records
    assert first["survived"] and not second["survived"], "the cases this test relies on"
    versus = tmp_path / "versus.json"
    versus.write_text(json.dumps({"records": [
        {"controller": "x", "scenario": "stress_wide", "episode": i, "steps": 10,
         "simulations": 0, "survived": False} for i in range(2)]}))
    out = tmp_path / "split.json"
    assert flow_split.main([str(run), "--versus", str(versus), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["episodes"] == {"all": [0, 1], "saved": [0], "the others": [1]}
    saved = doc["summaries"]["saved"]
    assert saved["total"] == first["simulations"] / first["steps"]
    assert saved["perfect trigger"] == pytest.approx(saved["total"] - saved["check"]
                                                     - saved["search_unfollowed"])
    assert "| perfect trigger |" in capsys.readouterr().out
    journal = run.with_name("run.journal.jsonl")
    assert flow_split.main([str(journal), "--out", str(tmp_path / "j.json")]) == 0
    assert json.loads((tmp_path / "j.json").read_text())["summaries"]["all"] == doc["summaries"]["all"]


def test_a_run_without_a_forecast_search_is_one_clear_error(tmp_path, capsys):
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"records": [
        {"controller": "expert", "scenario": "stress_wide", "episode": 0, "steps": 10,
         "simulations": 20, "survived": True}]}))
    assert flow_split.main([str(plain)]) == 2
    err = capsys.readouterr().err
    assert "splits its flows" in err and err.count("\n") == 1
