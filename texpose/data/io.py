"""File I/O with clear errors and atomic writes (no half-written file on a crash)."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np


class DataError(ValueError):
    """Input data is missing or malformed; the message names the file and the problem."""


def parse_id_list(text: str | None) -> list[int] | None:
    """'3,8,17' or a file with ids (commas/whitespace/newlines) -> [3, 8, 17]."""
    if text is None:
        return None
    p = Path(text)
    try:
        is_file = p.is_file()
    except OSError:  # a long id list is no valid file name (ENAMETOOLONG)
        is_file = False
    if is_file:
        text = p.read_text()
    try:
        return [int(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise DataError(f"{text!r}: expected comma-separated integer ids or a file of them") from None


def ensure_dir(path: str | Path) -> Path:
    """``mkdir -p path``; a file where a folder has to be raises :class:`DataError` naming that file
    (say an output folder given as the path of an existing file)."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((q for q in (path, *path.parents) if q.exists() and not q.is_dir()), path)
        need = "" if blocker == path else f" (needed for {path})"
        raise DataError(f"{blocker}: is a file, not a folder{need}") from None
    return path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the same folder; rename it onto ``path`` on success.

    The suffix is kept so writers that dispatch on the extension still work.
    """
    path = Path(path)
    ensure_dir(path.parent)
    if path.is_dir():  # os.replace would fail at the end, naming the temporary file instead
        raise DataError(f"{path}: is a folder; a file of this name is to be written")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes 0600 files; give the result the usual umask-based mode
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path: str | Path, text: str) -> None:
    """Atomic UTF-8 text write (UTF-8 whatever the locale: pages and configs are read back as UTF-8)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _json_default(o: Any):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> None:
    """Atomic JSON write (numpy scalars and arrays allowed)."""
    write_text(path, json.dumps(obj, indent=indent, default=_json_default) + "\n")


def read_json(path: str | Path) -> Any:
    """Read JSON; a missing or malformed file raises :class:`DataError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: malformed JSON at line {e.lineno} column {e.colno}: {e.msg}") from e


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Read an image; colour images come back RGB (OpenCV reads BGR)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: image not found")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DataError(f"{path}: unreadable image (corrupt or unsupported format)")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; grey images are expanded to 3 channels."""
    img = read_image(path, cv2.IMREAD_COLOR)
    return img


def write_image(path: str | Path, img: np.ndarray, jpeg_quality: int = 95) -> None:
    """Atomic PNG/JPEG write of an RGB(A) or single-channel image (uint8/uint16)."""
    path = Path(path)
    arr = np.asarray(img)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGBA2BGRA)
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if path.suffix.lower() in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(path.suffix, arr, params)
    if not ok:
        raise DataError(f"{path}: cannot encode image of shape {arr.shape} dtype {arr.dtype}")
    write_bytes(path, buf.tobytes())


def read_mask(path: str | Path) -> np.ndarray:
    """(H, W) bool mask from a PNG (any non-zero pixel is inside)."""
    m = read_image(path, cv2.IMREAD_UNCHANGED)
    if m.ndim == 3:
        m = m[..., 0]
    return m > 0


def write_exr(path: str | Path, channels: dict[str, np.ndarray]) -> None:
    """Atomic float32 EXR with named channels, each (H, W)."""
    import OpenEXR

    with atomic_path(path) as tmp:
        hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        chans = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
        with OpenEXR.File(hdr, chans) as f:
            f.write(str(tmp))


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Named channels of an EXR file as float32 arrays."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: EXR file not found")
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {k: np.asarray(c.pixels, dtype=np.float32) for k, c in f.channels().items()}


def write_depth(path: str | Path, depth_mm: np.ndarray, depth_scale: float = 1.0) -> None:
    """BOP depth PNG: uint16 value = depth_mm / depth_scale (0 = no depth).

    Raises if the range does not fit uint16 at this scale (pick a larger depth_scale).
    """
    d = np.asarray(depth_mm, dtype=np.float64) / depth_scale
    if np.nanmax(d, initial=0) > 65535:
        raise DataError(f"{path}: depth up to {np.nanmax(d) * depth_scale:.0f} mm does not fit uint16 "
                        f"with depth_scale {depth_scale}")
    write_image(path, np.round(np.nan_to_num(d)).astype(np.uint16))
