"""Reading ``.npz`` files as data: plain arrays only, and one clear error for anything else.

numpy's own messages for a file that is not such an archive name the wrong way out (a text
file "contains pickled (object) data ... load it unsafely using allow_pickle=True") or are a
``zipfile.BadZipFile`` traceback; :func:`read_npz` says what the file is not instead.
"""

from __future__ import annotations

import os
import zipfile

import numpy as np


class NpzError(ValueError):
    """A file that is not a numpy archive of plain arrays, or lacks an array it must hold."""


def read_npz(path: str | os.PathLike, what: str, needs: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every array of the archive at ``path`` (read without pickle). ``what`` names the kind
    of file expected, for the error; ``needs``: arrays it must hold. ``OSError`` (a missing
    or unreadable file) passes through."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (ValueError, KeyError, EOFError, zipfile.BadZipFile):
        raise NpzError(f"{path} is not {what} (not a numpy archive of plain arrays)") from None
    missing = [k for k in needs if k not in arrays]
    if missing:
        raise NpzError(f"{path} is not {what} (no {', '.join(missing)})")
    return arrays
