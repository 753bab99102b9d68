"""A training run's log: TensorBoard scalars and ``progress.csv``, one row per update."""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from hierzoo.atomic import atomic_write


def six_digits(value: Any) -> str:
    """A CSV cell: floats to 6 significant digits, None empty, anything else as it prints."""
    if value is None:
        return ""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


class Logger:
    """The same scalars to TensorBoard and to ``out/progress.csv``.

    ``columns`` are the CSV's, in order; a column is a TensorBoard tag when it holds a "/"
    (``charts/*``, ``losses/*``, as CleanRL logs) or when ``tags`` maps it to one, and each
    row's ``step`` column is its TensorBoard step. Resuming (``resume_step``) keeps the rows
    up to the checkpoint's step and drops the killed run's later ones, in both files.
    """

    def __init__(self, out: Path, columns: Sequence[str], resume_step: int | None = None,
                 step: str = "global_step", tags: Mapping[str, str] | None = None,
                 cell: Callable[[Any], str] = six_digits):
        from torch.utils.tensorboard import SummaryWriter

        self.columns, self.step, self.cell = list(columns), step, cell
        self.tags = {c: c for c in columns if "/" in c} | dict(tags or {})
        self.csv_path = Path(out) / "progress.csv"
        rows = []
        if resume_step is not None and self.csv_path.is_file():  # drop rows after the checkpoint
            with self.csv_path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r[step]) <= resume_step]
        # the kept rows replace the file in one rename (a kill here loses no curve), then
        # this run appends to it
        def header_and_rows(fh: IO[str]) -> None:
            writer = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

        atomic_write(self.csv_path, header_and_rows)
        self.file = self.csv_path.open("a", newline="")
        self.csv = csv.DictWriter(self.file, fieldnames=self.columns)
        # TensorBoard drops the events at and after purge_step: those of the killed run's
        # later updates, not the checkpoint's own; it reads event files in name order.
        if resume_step is not None:
            _after_the_newest_event_file(Path(out))
        self.tb = SummaryWriter(str(out), purge_step=None if resume_step is None
                                else resume_step + 1)

    def log(self, row: Mapping[str, Any]) -> None:
        """One row: every column's value (None or absent: an empty cell, no scalar)."""
        for column, tag in self.tags.items():
            value = row.get(column)
            if value is not None and math.isfinite(value):
                self.tb.add_scalar(tag, value, row[self.step])
        self.csv.writerow({c: self.cell(row.get(c)) for c in self.columns})
        self.file.flush()

    def close(self) -> None:
        self.tb.close()
        self.file.close()


def _after_the_newest_event_file(out: Path) -> None:
    """Wait until the clock has left the second of ``out``'s newest event file. TensorBoard
    names a file by its second, then host, pid and a counter, and reads the files in name
    order: a file started in the same second can sort before the killed run's ("10" < "9"),
    and the purge would then drop the resumed run's events instead of the killed run's."""
    seconds = [int(p.name.split(".")[3]) for p in out.glob("events.out.tfevents.*")
               if p.name.split(".")[3].isdigit()]
    while seconds and int(time.time()) <= max(seconds):
        time.sleep(0.05)
