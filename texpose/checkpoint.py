"""Checkpoints are data: how texpose reads its torch ``.pt`` files.

A ``.pt`` file is a pickle, and unpickling runs whatever function the file names (torch.load docs,
``weights_only``): a file naming ``os.system`` runs a shell command the moment it is opened. So every
checkpoint texpose reads goes through :func:`load_torch_file`, which loads with ``weights_only=True``:
tensors, dicts, lists, tuples, str, int, float, bool and None, nothing that calls code. What texpose
writes is that (see :func:`plain`). Checkpoints written before texpose saved plain data only also hold
numpy arrays, scalars and dtypes of numbers; those few numpy names are allowed too: they rebuild
numbers from bytes and call nothing a file could choose (object arrays stay refused).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .data.io import DataError

# what older texpose checkpoints hold besides plain data (numpy < 2 names): per-view flags and
# residuals as arrays, object diameters and dict keys as numpy scalars
_OLD_NUMPY_DATA = [np.core.multiarray._reconstruct, np.core.multiarray.scalar, np.ndarray, np.dtype,
                   *(type(np.dtype(c)) for c in "?bBhHiIlLqQefd")]


def _one_line(e: BaseException) -> str:
    """The part of an exception's message that says what is wrong, on one line."""
    s = str(e)
    if "WeightsUnpickler error:" in s:  # torch's refusal: a page of advice around one line of reason
        s = s.split("WeightsUnpickler error:", 1)[1]
        s = next((ln for ln in s.splitlines() if ln.strip()), s)
    elif s.startswith("Weights only load failed"):
        paras = [q for q in re.split(r"\n\s*\n", s)[1:] if q.strip() and not q.startswith("Check the doc")]
        s = paras[0] if paras else s
    s = " ".join(s.split())
    return s if len(s) <= 300 else s[:297] + "..."


def load_torch_file(path: str | Path, what: str, device: str | torch.device = "cpu") -> Any:
    """The object in a torch checkpoint file, loaded as data only; a missing, damaged or foreign file (one
    that would run code when unpickled included: its code never runs) raises :class:`DataError` naming
    ``path`` and ``what`` (e.g. "pose checkpoint") in one line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")
    try:
        # weights_only: a checkpoint is data; unpickling anything else runs code (torch.load docs)
        with torch.serialization.safe_globals(_OLD_NUMPY_DATA):
            return torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises pickle, zip, EOF and runtime errors for a damaged file
        if "Weights only load failed" in str(e) or "WeightsUnpickler" in str(e):
            m = re.search(r"GLOBAL ([\w.]+)", str(e))  # the function the file would have called
            why = (f"it names {m.group(1)}, code that unpickling it would run" if m
                   else f"it holds more than tensors and plain data: {_one_line(e)}")
            raise DataError(f"{path}: not a texpose {what} ({why}); texpose reads checkpoints as data "
                            f"and never runs code from one") from None
        raise DataError(f"{path}: cannot read the {what} ({type(e).__name__}: {_one_line(e)})") from None


def plain(obj: Any) -> Any:
    """``obj`` (dicts, lists, tuples of numbers and strings) with numpy arrays as lists and numpy
    scalars as Python numbers, dict keys included: what a checkpoint holds beside its tensors."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {plain(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(plain(v) for v in obj)
    return obj


__all__ = ["load_torch_file", "plain"]
