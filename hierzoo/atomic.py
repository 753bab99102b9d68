"""Write a file so that readers see the old version or the new one, never half of either."""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

# the process's umask, read once (os.umask can only be read by setting it)
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: str | os.PathLike, write: Callable[[IO[Any]], None],
                 binary: bool = False) -> None:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it over ``path``.

    A failure or an interruption leaves ``path`` as it was and no temporary file behind. The
    file gets the mode ``open`` would give it (an existing file's own, else 0o666 less the
    umask), not the temporary file's owner-only 0o600.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = stat.S_IMODE(path.stat().st_mode) if path.exists() else 0o666 & ~_UMASK
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, mode)
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as fh:
            write(fh)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """``Path(path).write_text(text)`` that an interruption cannot truncate (:func:`atomic_write`)."""
    atomic_write(path, lambda fh: fh.write(text))


def check_writable_dir(directory: str | os.PathLike) -> None:
    """Create ``directory`` if needed and prove a file can be written there, before any work
    (an ``OSError`` otherwise: read-only, not a directory, no permission)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".", suffix=".probe")
    os.close(fd)
    os.unlink(tmp)
