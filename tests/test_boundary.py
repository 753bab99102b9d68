"""One grid2op boundary: versions checked at import, private names in one folder, scripts
that import the package and never edit ``sys.path``."""

from __future__ import annotations

import ast
from pathlib import Path

import grid2op
import pytest

from hierzoo.predict import grid2op_private

ROOT = Path(__file__).resolve().parents[1]


def private_accesses(path: Path) -> list[int]:
    """Lines of ``obj._name`` (not dunder) on anything but ``self``, ``cls`` and ``super()``
    (a subclass extending its own hooks)."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text())):
        own = (isinstance(node, ast.Attribute)
               and ((isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                    or (isinstance(node.value, ast.Call) and isinstance(node.value.func, ast.Name)
                        and node.value.func.id == "super")))
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                and not node.attr.startswith("__") and not own):
            lines.append(node.lineno)
    return lines


def test_another_grid2op_version_is_a_one_line_error(monkeypatch):
    monkeypatch.delenv(grid2op_private.OPT_OUT, raising=False)
    monkeypatch.setattr(grid2op, "__version__", "9.9.9")
    with pytest.raises(grid2op_private.UnsupportedVersionError) as err:
        grid2op_private.check_versions()
    message = str(err.value)
    assert "\n" not in message and "9.9.9" in message and "1.12.6" in message
    assert grid2op_private.OPT_OUT in message
    monkeypatch.setenv(grid2op_private.OPT_OUT, "1")
    grid2op_private.check_versions()  # the opt-out lets it through


def test_private_names_live_in_one_folder():
    offenders = []
    for folder in ("hierzoo", "eval", "train", "examples", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            if path.parent == ROOT / "hierzoo" / "predict" or path.name == Path(__file__).name:
                continue
            offenders += [f"{path.relative_to(ROOT)}:{n}" for n in private_accesses(path)]
    assert not offenders


def test_scripts_never_edit_sys_path():
    scripts = [p for folder in ("eval", "train", "examples") for p in (ROOT / folder).rglob("*.py")]
    assert scripts
    assert not [p.name for p in scripts if "sys.path.insert" in p.read_text()]


def imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` or ``from … import`` of this file names, at any depth."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_the_package_and_the_scripts_never_import_a_script():
    """``python eval/x.py`` puts eval/ first on sys.path, not the checkout: an import of
    ``eval.y`` (or ``train.y``) there fails, even lazily inside a function."""
    offenders = []
    for folder in ("hierzoo", "eval", "train", "examples"):
        for path in (ROOT / folder).rglob("*.py"):
            bad = {m for m in imported_modules(path)
                   if m.split(".")[0] in ("eval", "train", "examples")}
            offenders += [f"{path.relative_to(ROOT)}: {m}" for m in sorted(bad)]
    assert not offenders


def test_one_module_starts_worker_processes():
    """hierzoo/workers.py is the one supervised pool: no other module of the package or
    script imports multiprocessing or makes Ray actors (``ray.remote``)."""
    offenders = []
    for folder in ("hierzoo", "eval", "train"):
        for path in (ROOT / folder).rglob("*.py"):
            name = str(path.relative_to(ROOT))
            if name == "hierzoo/workers.py":
                continue
            mp = {m for m in imported_modules(path) if m.split(".")[0] == "multiprocessing"}
            if mp or "ray.remote" in path.read_text():
                offenders.append(name)
    assert not offenders
