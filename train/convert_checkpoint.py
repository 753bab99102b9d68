"""Convert a trusted older checkpoint (numpy RNG state inside) to tensors and plain types.

Checkpoints written before hierzoo loaded them weights-only kept numpy's legacy RNG state
as a numpy array, which the safe loader refuses. This reads such a file with numpy's array
type alone allowed on top of torch's safe set (so still no arbitrary code runs), turns
every numpy array into a tensor (unsigned integers into int64) and every numpy scalar into
a Python number, checks the weights are unchanged, and writes the result atomically::

    python train/convert_checkpoint.py checkpoints/hier.pt            # in place
    python train/convert_checkpoint.py old.pt --out new.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from hierzoo.policy import load_checkpoint, save_checkpoint  # noqa: E402


def numpy_globals() -> list[Any]:
    """The numpy names an array's pickle needs: its reconstructor, class and dtypes."""
    dtypes = [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    return [np._core.multiarray._reconstruct, np._core.multiarray.scalar, np.ndarray, np.dtype,
            *dtypes]


def to_plain(value: Any) -> Any:
    """``value`` with numpy arrays as tensors and numpy scalars as Python numbers."""
    if isinstance(value, np.ndarray):
        kind = value.dtype.kind
        return torch.from_numpy(value.astype(np.int64) if kind == "u" else value.copy())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return type(value)((k, to_plain(v)) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return type(value)(to_plain(v) for v in value)
    return value


def convert(src: Path, dst: Path) -> None:
    with torch.serialization.safe_globals(numpy_globals()):
        data = torch.load(src, map_location="cpu", weights_only=True)
    plain = to_plain(data)
    payload = {k: v for k, v in plain.items() if k != "format"}
    save_checkpoint(dst, payload)
    back = load_checkpoint(dst)  # the safe loader must take it now
    for name, tensor in data["model"].items():
        if not torch.equal(tensor, back["model"][name]):
            raise SystemExit(f"error: weight {name} changed in the conversion")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="default: in place")
    args = parser.parse_args(argv)
    convert(args.checkpoint, args.out or args.checkpoint)
    print(f"{args.checkpoint} -> {args.out or args.checkpoint}: tensors and plain types only")
    return 0


if __name__ == "__main__":
    sys.exit(main())
