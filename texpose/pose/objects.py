"""What the estimator needs to know of each object: NOCS box, diameter, symmetries."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.bop import ModelInfo
from ..geometry.mesh import Mesh
from ..geometry.symmetry import symmetry_transforms
from .crops import NocsBox


@dataclass
class ObjectModel:
    """obj_id; NOCS box (center mm, diag mm); diameter mm; syms (S, 4, 4) symmetry transforms
    (identity first) or None for an asymmetric object."""

    obj_id: int
    nocs: NocsBox
    diameter: float
    syms: np.ndarray | None = None

    @classmethod
    def from_mesh(cls, obj_id: int, mesh: Mesh, info: ModelInfo | None = None) -> "ObjectModel":
        diameter = float(info.diameter) if info is not None else mesh.diameter
        syms = None
        if info is not None and info.is_symmetric:
            # coarser steps than evaluation (5 % of d): enough to pick a canonical equivalent
            syms = symmetry_transforms(info.symmetries_discrete, info.symmetries_continuous, diameter, 0.05)
        return cls(obj_id, NocsBox.from_bounds(mesh.bbox_min, mesh.bbox_max), diameter, syms)

    def to_dict(self) -> dict:
        return {"obj_id": self.obj_id, "nocs_center": self.nocs.center.tolist(), "nocs_diag": self.nocs.diag,
                "diameter": self.diameter, "syms": None if self.syms is None else self.syms.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectModel":
        return cls(int(d["obj_id"]), NocsBox(np.asarray(d["nocs_center"], float), float(d["nocs_diag"])),
                   float(d["diameter"]), None if d["syms"] is None else np.asarray(d["syms"], float))
