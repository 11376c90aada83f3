"""BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time`` (R 9 values row-major,
t 3 values in mm, both space-separated)."""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.conventions import make_T
from ..geometry.rotations import is_rotation
from .bop import ROT_ATOL
from .io import DataError, write_text

HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass
class PoseEstimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    T_m2c: np.ndarray
    time: float = -1.0


def read_results(path: str | Path) -> list[PoseEstimate]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: results file not found")
    out = []
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return out
    start = 1 if rows[0] and rows[0][0].strip() == "scene_id" else 0
    for ln, row in enumerate(rows[start:], start=start + 1):
        if not row:
            continue
        if len(row) != 7:
            raise DataError(f"{path}: line {ln}: expected 7 columns {HEADER}, got {len(row)}")
        try:
            R = np.array([float(x) for x in row[4].split()]).reshape(3, 3)
            t = np.array([float(x) for x in row[5].split()]).reshape(3)
            est = PoseEstimate(int(row[0]), int(row[1]), int(row[2]), float(row[3]), make_T(R, t), float(row[6]))
        except ValueError as e:
            raise DataError(f"{path}: line {ln}: {e}") from None
        if not is_rotation(R, atol=ROT_ATOL):
            raise DataError(f"{path}: line {ln}: R is not a rotation")
        out.append(est)
    return out


def write_results(path: str | Path, ests: list[PoseEstimate]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for e in ests:
        R = " ".join(repr(float(x)) for x in e.T_m2c[:3, :3].reshape(-1))
        t = " ".join(repr(float(x)) for x in e.T_m2c[:3, 3])
        w.writerow([e.scene_id, e.im_id, e.obj_id, repr(float(e.score)), R, t, repr(float(e.time))])
    write_text(path, buf.getvalue())
