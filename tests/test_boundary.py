"""One grid2op boundary: versions checked at import, private names in one folder, scripts
that import the package and never edit ``sys.path``."""

from __future__ import annotations

import ast
from pathlib import Path

import grid2op
import pytest

from hierzoo import _grid2op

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
    monkeypatch.delenv(_grid2op.OPT_OUT, raising=False)
    monkeypatch.setattr(grid2op, "__version__", "9.9.9")
    with pytest.raises(_grid2op.UnsupportedVersionError) as err:
        _grid2op.check_versions()
    message = str(err.value)
    assert "\n" not in message and "9.9.9" in message and "1.12.6" in message
    assert _grid2op.OPT_OUT in message
    monkeypatch.setenv(_grid2op.OPT_OUT, "1")
    _grid2op.check_versions()  # the opt-out lets it through


def test_private_names_live_in_one_folder():
    offenders = []
    for folder in ("hierzoo", "eval", "train", "examples", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            if (path == ROOT / "hierzoo" / "_grid2op.py" or path.parent == ROOT / "hierzoo" / "predict"
                    or path.name == Path(__file__).name):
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


#: The package's floors, bottom first: a module imports only from its own floor or below,
#: so no import runs back up (the protocols sit under the cycle, the planners over it).
FLOORS = (
    ("_grid2op", "checks", "atomic", "data", "npz", "workers"),
    ("grid", "predict"),
    ("actions",),
    ("shields", "planner"),
    ("cycle",),
    ("env_options", "aec"),
    ("parallel",),
    ("planners",),
    ("controllers",),
    ("grid2op_agent",),
    ("evaluation",),
    ("training",),
)


def _floor(module: str) -> int | None:
    """The floor of a ``hierzoo.*`` module name (None outside the package, or the root)."""
    parts = module.split(".")
    if parts[0] != "hierzoo" or len(parts) == 1:
        return None
    return next(i for i, names in enumerate(FLOORS) if parts[1] in names)


def test_no_import_runs_back_up_a_floor():
    offenders = []
    for path in (ROOT / "hierzoo").rglob("*.py"):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        own = _floor(module.removesuffix(".__init__"))
        if own is None:  # the root __init__ is the public face, above everything
            continue
        for name in imported_modules(path):
            floor = _floor(name)
            if floor is not None and floor > own:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not offenders


def test_import_hierzoo_loads_no_learner_solver_or_cluster():
    """torch, cvxpy and ray load when a planner, optim or a cluster needs them, not before
    (plotly comes with grid2op itself, through pandapower)."""
    import subprocess
    import sys

    code = ("import sys, hierzoo, hierzoo.controllers; "
            "print(sorted(m for m in ('torch', 'cvxpy', 'ray') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.strip()
    assert out == "[]"
