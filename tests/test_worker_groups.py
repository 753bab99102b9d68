"""``pytest -n 2``'s groups (tests/conftest.py) name tests that exist: a renamed test would
leave its group silently and build its module fixture on both workers."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import WORKER_GROUPS


def test_every_worker_group_names_an_existing_file_or_test():
    here = Path(__file__).parent
    for key in WORKER_GROUPS:
        file, _, test = key.partition("::")
        assert (here / file).is_file(), key
        if test:
            tree = ast.parse((here / file).read_text())
            names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
            assert test in names, key
