"""The package reads only files it ships: through importlib.resources, never by walking up
to the checkout, so ``pip install .`` (no ``-e``) runs the scenarios and the shipped planners."""

from __future__ import annotations

import ast
import fnmatch
from pathlib import Path

import pytest
import tomllib

from hierzoo import data
from hierzoo.controllers import CHECKPOINT_DIR, resolve_controller
from hierzoo.evaluation.scenarios import get_scenario, stress_data
from hierzoo.evaluation.training_episodes import training_pool

ROOT = Path(__file__).resolve().parents[1]


def test_no_module_of_the_package_walks_up_to_the_checkout():
    offenders = []
    for path in (ROOT / "hierzoo").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr == "parents":
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders


def test_every_shipped_file_is_package_data_and_resolves():
    shipped = [p.relative_to(data.data_dir()).as_posix() for p in data.data_dir().rglob("*")
               if p.is_file() and p.suffix in (".json", ".pt")]
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text()
                          )["tool"]["setuptools"]["package-data"]["hierzoo.data"]
    assert {"stress_cases.json", "stress_wide.json", "checkpoints/hier.pt",
            "checkpoints/flat.pt"} <= set(shipped)
    assert [f for f in shipped if not any(fnmatch.fnmatch(f, g) for g in globs)] == []
    assert all(data.data_file(f).is_file() for f in shipped)
    assert data.data_dir() == Path(data.__file__).parent  # inside the package imported


def test_readers_use_the_shipped_files():
    assert [ep.case_id for ep in get_scenario("stress").episodes] == stress_data()["eval_ids"]
    pool, held = training_pool("l2rpn_case14_sandbox")
    assert pool and held and len(held) == len(stress_data()["eval_ids"])
    spec = resolve_controller("hier+safer")
    assert Path(spec.checkpoint) == (CHECKPOINT_DIR / "hier.pt").resolve()
    assert Path(spec.checkpoint).is_relative_to(data.data_dir())


def test_the_checkouts_checkpoints_folder_is_the_shipped_one():
    assert (ROOT / "checkpoints").resolve() == CHECKPOINT_DIR.resolve()


def test_a_missing_shipped_file_is_a_one_line_error(monkeypatch, tmp_path):
    with pytest.raises(data.MissingDataError) as err:
        data.data_file("stress_nowhere.json")
    assert "\n" not in str(err.value) and "stress_nowhere.json" in str(err.value)
    assert "reinstall" in str(err.value)
    monkeypatch.setattr(data, "data_dir", lambda: tmp_path)  # an install that lost its data
    stress_data.cache_clear()
    try:
        with pytest.raises(data.MissingDataError, match="stress_cases.json is missing"):
            training_pool("l2rpn_case14_sandbox")  # no silent empty pool
    finally:
        stress_data.cache_clear()
