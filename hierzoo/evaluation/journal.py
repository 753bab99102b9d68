"""A run's journal: every finished episode record, one JSON line each, flushed as it lands.

A long evaluation killed at 90% keeps its 90%: ``--resume`` reads the journal, plays only
the episodes it lacks and writes the outputs an uninterrupted run would have written (the
records are seeded one by one, so a record does not depend on when or where it was played).
The first line names the run (controllers, scenarios, seed, caps, code version), so that a
resume of another run is refused instead of mixing two runs' records. A line cut short by a
kill (the last one) is dropped and its episode played again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, TextIO

#: The first line's marker, so that any other JSON-lines file is refused.
MAGIC = "hierzoo-journal/1"


class JournalError(ValueError):
    """A journal that is not this run's (or not a journal): one line for the user."""


def record_key(record: dict[str, Any]) -> tuple[str, str, int]:
    """What identifies an episode within a run: (controller, scenario, episode index)."""
    return record["controller"], record["scenario"], int(record["episode"])


def read(path: Path, run: dict[str, Any]) -> dict[tuple[str, str, int], dict[str, Any]]:
    """The records of the journal at ``path`` by :func:`record_key`, after checking its first
    line names ``run``; empty when there is no journal."""
    if not path.exists():
        return {}
    lines = path.read_text().splitlines()
    try:
        head = json.loads(lines[0]) if lines else None
    except ValueError:
        head = None
    if not isinstance(head, dict) or head.get("journal") != MAGIC:
        raise JournalError(f"{path} is not a hierzoo journal: remove it or pick another --out")
    if head.get("run") != run:
        theirs = head.get("run") if isinstance(head.get("run"), dict) else {}
        diff = _differing(run, theirs)
        way = ("without --resume, to play it again on them" if not _played_differently(run, theirs)
               else "or give another --out")
        raise JournalError(f"{path} belongs to another run (differs in {', '.join(diff)}): "
                           f"resume it with the same options, code and checkpoints, {way}")
    records: dict[tuple[str, str, int], dict[str, Any]] = {}
    for number, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
            records[record_key(rec)] = rec
        except (ValueError, KeyError, TypeError):
            if number != len(lines):  # only the last line may be cut short by a kill
                raise JournalError(f"{path}:{number} is not a record: the journal is damaged"
                                   ) from None
    return records


#: What a run may change and still replace its own results: the code (a rerun after a
#: commit) and its checkpoints' files (a run evaluated again after more training).
REPLAYABLE = ("code",)
CHECKPOINT_KEYS = ("checkpoint", "checkpoint_sha256")


def _differing(run: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    return sorted(k for k in {*run, *theirs} if run.get(k) != theirs.get(k))


def _played(run: dict[str, Any]) -> dict[str, Any]:
    """``run`` without what a rerun of the same run may change (:data:`REPLAYABLE`, and each
    controller's checkpoint file and digest)."""
    out = {k: v for k, v in run.items() if k not in REPLAYABLE}
    if isinstance(out.get("controllers"), dict):
        out["controllers"] = {name: ({k: v for k, v in spec.items() if k not in CHECKPOINT_KEYS}
                                     if isinstance(spec, dict) else spec)
                              for name, spec in out["controllers"].items()}
    return out


def _played_differently(run: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    return _differing(_played(run), _played(theirs))


def other_run(path: Path, run: dict[str, Any]) -> list[str]:
    """What the run journalled at ``path`` plays differently from ``run`` (its controllers,
    scenarios, seed, ...; not the code or a controller's checkpoint file, so a rerun after a
    commit or after more training replaces its own results); empty when there is no journal
    there, or not a readable one."""
    try:
        head = json.loads(path.read_text().split("\n", 1)[0])
    except (OSError, ValueError):
        return []
    theirs = head.get("run") if isinstance(head, dict) and head.get("journal") == MAGIC else None
    return _played_differently(run, theirs) if isinstance(theirs, dict) else []


class Journal:
    """Appends records to ``path`` (created with ``run`` as its first line, or continued)."""

    def __init__(self, path: Path, run: dict[str, Any], resume: bool) -> None:
        self.path = path
        keep = resume and path.exists()
        if keep:  # drop a last line cut short by a kill before appending
            text = path.read_text()
            if text and not text.endswith("\n"):
                path.write_text(text[: text.rfind("\n") + 1])
        self._fh: TextIO = path.open("a" if keep else "w", encoding="utf-8")
        if not keep:
            self._write({"journal": MAGIC, "run": run})

    def _write(self, obj: dict[str, Any]) -> None:
        self._fh.write(json.dumps(obj, allow_nan=False) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, record: dict[str, Any]) -> None:
        """One finished episode, on disk before the next one is reported."""
        self._write(record)

    def close(self) -> None:
        self._fh.close()


def journal_path(out: Path) -> Path:
    """The journal beside a results file ``out`` (``X.json`` → ``X.journal.jsonl``)."""
    return out.with_name(out.stem + ".journal.jsonl")


def read_records(path: Path) -> dict[tuple[str, str, int], dict[str, Any]]:
    """The records of any run's output, by :func:`record_key`: a journal (perhaps of a
    killed run), ``paper.json`` or an ``eval/evaluate.py`` JSON file. A ValueError names a
    file that holds none."""
    if path.suffix == ".jsonl":
        with path.open() as fh:
            head = json.loads(fh.readline() or "{}")
        return read(path, head.get("run"))
    found = json.loads(path.read_text()).get("records")
    if isinstance(found, dict):  # paper.json: scenario -> controller -> records
        rows = [r for by_ctrl in found.values() for recs in by_ctrl.values() for r in recs]
    elif isinstance(found, list):
        rows = found
    else:
        raise ValueError(f"{path} holds no records: give a journal, paper.json or an "
                         "eval/evaluate.py JSON file")
    return {record_key(r): r for r in rows}
