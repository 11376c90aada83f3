"""File I/O with clear errors and atomic writes (no half-written file on a crash)."""
from __future__ import annotations

import errno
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


def parse_id_list(text: str | None, what: str = "id list") -> list[int] | None:
    """'3,8,17' -> [3, 8, 17]; '@FILE' -> the ids in FILE (commas/whitespace/newlines). A bare value is
    always ids, never a file (``--images 8`` is image 8 even where a file ``8`` exists). ``what`` names the
    argument in errors (e.g. "--images"); an empty list is an error."""
    if text is None:
        return None
    if text.startswith("@"):
        return read_id_file(text[1:], what)
    if not text.replace(",", " ").split():
        raise DataError(f"{what} is empty" + (f" ({text!r})" if text else "")
                        + ": give ids like '3,8,17' or @FILE for a file of them")
    try:
        return [int(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise DataError(f"{what} {text!r}: expected comma-separated integer ids (or @FILE: a file of them)") from None


def read_id_file(path: str | Path, what: str = "id list") -> list[int]:
    """The ids in a file (commas, whitespace or newlines between them); a missing, unreadable, malformed
    or empty file raises :class:`DataError` naming it."""
    path = Path(path).expanduser()
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise DataError(f"{what} @{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{what} @{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    ids = []
    for x in text.replace(",", " ").split():
        try:
            ids.append(int(x))
        except ValueError:
            raise DataError(f"{what} @{path}: {x[:40]!r} is not an integer id (ids separated by commas, "
                            f"spaces or newlines)") from None
    if not ids:
        raise DataError(f"{what} @{path}: the file holds no ids")
    return ids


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
        try:
            yield tmp
            os.chmod(tmp, default_file_mode())  # mkstemp makes 0600 files; the usual umask-based mode
            os.replace(tmp, path)
        except Exception as e:
            full = disk_full_error(e, path)
            if full is not None:  # torch.save, USD and others say so in their own words, or not at all
                raise full from e
            raise
    finally:
        if tmp.exists():
            tmp.unlink()


def default_file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: 0666 less the umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


#: errnos of a write that found no room: the disk full, or the user's quota used up
NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def disk_full_error(e: BaseException, path: str | Path) -> OSError | None:
    """An ``OSError(ENOSPC)`` naming ``path`` when the failed write ``e`` of ``path`` ran out of disk space,
    else None. Writers report a full disk differently: an OSError without the file name (a plain write),
    a RuntimeError without an errno (torch.save: "unexpected pos ..."), a pxr.Tf.ErrorException (USD);
    so besides the errno and the message, a failure is taken for a full disk when the folder has (almost)
    no free space left."""
    if isinstance(e, DataError) or (isinstance(e, OSError) and e.errno not in NO_SPACE):
        return None
    full = isinstance(e, OSError) or "No space left on device" in str(e) or "Disk quota exceeded" in str(e)
    if not full:
        try:
            st = os.statvfs(Path(path).parent)
            free = (st.f_bfree if os.geteuid() == 0 else st.f_bavail) * st.f_frsize
        except OSError:
            return None
        full = free < (1 << 20)
    if not full:
        return None
    code = e.errno if isinstance(e, OSError) and e.errno in NO_SPACE else errno.ENOSPC
    return OSError(code, os.strerror(code), str(path))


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
