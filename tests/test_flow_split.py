"""eval/flow_split.py: a forecast search's power flows split by what they paid for."""

from __future__ import annotations

import json

import pytest
from conftest import load_script

from hierzoo.agents.controllers import CHECKPOINT_DIR

flow_split = load_script("eval/flow_split.py")


def test_the_parts_add_up_to_each_records_flows_and_saved_episodes_are_split_out(tmp_path, capsys):
    """stress_wide 0 and 1 with hier_forecast.pt: every record's parts sum to its flows; a
    reference run that lost both makes the one this run survives (0) the saved one."""
    versus = tmp_path / "versus.json"
    versus.write_text(json.dumps({"records": [
        {"controller": "x", "scenario": "stress_wide", "episode": i, "steps": 10,
         "simulations": 0, "survived": False} for i in range(2)]}))
    out = tmp_path / "split.json"
    assert flow_split.main(["--checkpoint", str(CHECKPOINT_DIR / "hier_forecast.pt"),
                            "--episodes", "2", "--versus", str(versus), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    for rec in doc["records"]:
        assert sum(rec["parts"].values()) == rec["simulations"] > 0
    first, second = doc["records"]
    assert first["survived"] and not second["survived"], "the cases this test relies on"
    assert set(doc["summaries"]) == {"all", "saved", "the others"}
    saved = doc["summaries"]["saved"]
    assert saved["total"] == first["simulations"] / first["steps"]
    assert saved["perfect trigger"] == pytest.approx(saved["total"] - saved["check"]
                                                     - saved["search_unfollowed"])
    assert "| perfect trigger |" in capsys.readouterr().out


def test_a_controller_without_a_forecast_search_is_one_clear_error(capsys):
    assert flow_split.main(["--checkpoint", str(CHECKPOINT_DIR / "hier.pt"), "--episodes", "1"]) == 2
    assert "runs no forecast search" in capsys.readouterr().err
