"""The files hierzoo ships: the committed stress case lists and the trained planners.

They live inside the package and are found through :mod:`importlib.resources`, so a
checkout, ``pip install -e .`` and ``pip install .`` all read the same files. A checkout's
top-level ``checkpoints`` is a link to :data:`CHECKPOINTS` here, so
``--checkpoint checkpoints/hier.pt`` names the shipped planner from the repository root.

| file | written by |
|---|---|
| ``stress_cases.json`` | ``python eval/find_stress_cases.py`` |
| ``stress_wide.json`` | ``python eval/find_stress_cases.py --wide`` |
| ``idf_stress.json`` | ``python eval/find_stress_cases.py --idf`` |
| ``checkpoints/*.pt`` | ``train/imitate.py``, ``train/ppo.py`` (how: ``checkpoints/README.md``) |
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

STRESS_CASES = "stress_cases.json"
STRESS_WIDE = "stress_wide.json"
IDF_STRESS = "idf_stress.json"
CHECKPOINTS = "checkpoints"


class MissingDataError(FileNotFoundError):
    """A file hierzoo ships is not where the package keeps it."""


def data_dir() -> Path:
    """The folder of the shipped files (where their writers write them)."""
    root = files(__name__)
    if not isinstance(root, Path):  # a zipped install: torch and json need real files
        raise MissingDataError(f"hierzoo's data ({root}) is not a folder on disk: install "
                               "hierzoo unzipped (pip install .)")
    return root


def data_file(name: str) -> Path:
    """The shipped file ``name`` (``stress_cases.json``, ``checkpoints/hier.pt``); a missing
    one is a :class:`MissingDataError` saying how to get it back."""
    path = data_dir() / name
    if not path.is_file():
        raise MissingDataError(f"hierzoo's data file {path} is missing: restore it "
                               f"(git checkout -- hierzoo/data/{name}) or reinstall hierzoo")
    return path
