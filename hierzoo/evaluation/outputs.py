"""What an evaluation writes: versions of everything, and results files written atomically."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Any

import hierzoo
from hierzoo.atomic import atomic_write, check_writable_dir
from hierzoo.evaluation import report

#: The folder the package is imported from: a checkout's root, or site-packages.
SOURCE_ROOT = Path(hierzoo.__file__).resolve().parent.parent


class EvaluationError(ValueError):
    """A bad input, reported as one line and exit code 2."""


def git_version(short: bool = True) -> str:
    """The commit of the checkout hierzoo runs from (``-dirty`` when tracked files differ),
    or "" for an installed copy (even one whose site-packages sits inside a repository)."""
    try:
        top, commit = subprocess.run(
            ["git", "rev-parse", "--show-toplevel", *(["--short"] if short else []), "HEAD"],
            cwd=SOURCE_ROOT, capture_output=True, text=True, check=True,
            timeout=5).stdout.split()
        if Path(top).resolve() != SOURCE_ROOT:
            return ""
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=SOURCE_ROOT, capture_output=True, text=True, check=True,
                               timeout=5).stdout
    except (OSError, subprocess.SubprocessError, ValueError):
        return ""
    return commit + ("-dirty" if dirty.strip() and not short else "")


def versions() -> dict[str, str]:
    out = {p: version(p) for p in ("hierzoo", "grid2op", "lightsim2grid", "pettingzoo",
                                   "torch", "numpy")}
    out["python"] = sys.version.split()[0]
    out["git"] = git_version()
    return out


def check_writable(out: Path) -> None:
    """Fail before any episode runs if ``out`` (and its CSV/MD siblings) cannot be written."""
    if out.is_dir():
        raise EvaluationError(f"--out {out} is a directory: give a file name like results.json")
    try:
        check_writable_dir(out.parent)
    except OSError as exc:
        raise EvaluationError(f"cannot write --out {out}: {exc.strerror or exc}") from None


def write_results(out: Path, document: dict[str, Any]) -> None:
    """JSON at ``out``, CSV and Markdown beside it (same stem), each atomically."""
    records = document["records"]
    atomic_write(out.with_suffix(".csv"), lambda fh: report.write_csv(fh, records))
    atomic_write(out.with_suffix(".md"), lambda fh: fh.write(report.results_markdown(document)))
    atomic_write(out, lambda fh: json.dump(document, fh, indent=1, allow_nan=False))
