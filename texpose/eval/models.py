"""The object models the pose metrics read: ``models_eval/`` points and ``models_info.json`` entries."""
from __future__ import annotations

import logging

import numpy as np
import trimesh

from ..data.bop import BopDataset, ModelInfo
from ..data.io import DataError

log = logging.getLogger(__name__)


def load_eval_points(dataset: BopDataset, obj_id: int, models_dir: str | None = None) -> np.ndarray:
    """Model vertices (N, 3) mm used by the metrics (BOP: models_eval/)."""
    for d in ([models_dir] if models_dir else ["models_eval", "models"]):
        p = dataset.root / d / f"obj_{obj_id:06d}.ply"
        if p.is_file():
            m = trimesh.load(p, process=False, force="mesh")
            return np.asarray(m.vertices, dtype=np.float64)
    raise DataError(f"{dataset.root}: no model for object {obj_id} in models_eval/ or models/")


def known_objects(dataset: BopDataset, models_dir: str | None = None) -> set[int]:
    """The objects the dataset knows: a ``models_info.json`` entry or a model file (obj_NNNNNN.ply in
    models/, models_eval/ or ``models_dir``). Estimates of any other id cannot be scored."""
    ids = set(dataset.models_info)
    for d in {dataset.models_dir, dataset.root / "models_eval", *([dataset.root / models_dir] if models_dir else [])}:
        ids |= {int(p.stem[4:]) for p in d.glob("obj_*.ply") if p.stem[4:].isdigit()}
    return ids


def model_info(dataset: BopDataset, obj_id: int, pts: np.ndarray) -> ModelInfo:
    """The object's models_info.json entry; without one, the diameter and box of ``pts`` and no
    symmetries (a warning says so: a symmetric object is then scored with ADD, not ADD-S)."""
    if obj_id in dataset.models_info:
        return dataset.models_info[obj_id]
    from ..geometry.mesh import model_diameter

    lo, hi = pts.min(0), pts.max(0)
    info = ModelInfo(obj_id, model_diameter(pts), lo, hi - lo)
    log.warning("%s: no entry for object %d: its diameter is taken from its model points (%.1f mm) and it has "
                "no known symmetries, so it is scored as a non-symmetric object (ADD, not ADD-S) unless "
                "--symmetric names it", dataset.models_dir / "models_info.json", obj_id, info.diameter)
    return info
