"""CropBank: labelled crops held in memory (the unit the trainer consumes).

Arrays (N = crops, S = input size, s = S / 2):
rgb (N, S, S, 3) uint8; fg (N, S, S) uint8, the share of each pixel that is not
background (object or occluder, 255: all; background replacement paints the rest:
fg * rgb + (1 - fg) * background) or None when the background is real; mask_visib (N, s, s) bool; mask (N, s, s) bool amodal; xyz (N, s, s, 3)
float32 NOCS (0 outside the mask, symmetry-aware); K_crop (N, 3, 3) intrinsics of
the S x S crop; T_m2c (N, 4, 4) mm (the symmetry equivalent used for xyz);
obj_index (N,) int into the trainer's obj_ids.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from ..data.io import DataError, atomic_path


def as_coverage(fg: np.ndarray) -> np.ndarray:
    """A foreground mask (bool, from banks of before coverage) or coverage as uint8 coverage."""
    return fg.astype(np.uint8) * 255 if fg.dtype == bool else fg.astype(np.uint8)


@dataclass
class CropBank:
    rgb: np.ndarray
    fg: np.ndarray | None
    mask_visib: np.ndarray
    mask: np.ndarray
    xyz: np.ndarray
    K_crop: np.ndarray
    T_m2c: np.ndarray
    obj_index: np.ndarray

    def __len__(self) -> int:
        return len(self.rgb)

    def __post_init__(self):
        if self.fg is not None:
            self.fg = as_coverage(self.fg)
        n = len(self.rgb)
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and len(v) != n:
                raise ValueError(f"CropBank.{f.name} has {len(v)} entries, rgb has {n}")

    @classmethod
    def concat(cls, banks: list["CropBank"]) -> "CropBank":
        if not banks:
            raise ValueError("no crop banks to concatenate")
        kw = {}
        for f in fields(cls):
            vals = [getattr(b, f.name) for b in banks]
            if f.name == "fg":
                if all(v is None for v in vals):
                    kw["fg"] = None
                    continue
                vals = [as_coverage(v) if v is not None else np.full(b.rgb.shape[:3], 255, np.uint8)
                        for v, b in zip(vals, banks)]
            kw[f.name] = np.concatenate(vals)
        return cls(**kw)

    def select(self, obj_indices: list[int]) -> "CropBank":
        """The crops of these objects (indices into the old obj_ids), re-indexed 0.. in that order."""
        remap = np.full(int(self.obj_index.max(initial=0)) + 1, -1, np.int64)
        remap[np.asarray(obj_indices, np.int64)] = np.arange(len(obj_indices))
        new = remap[self.obj_index]
        keep = new >= 0
        kw = {f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[keep]) for f in fields(self)}
        kw["obj_index"] = new[keep]
        return CropBank(**kw)

    def save(self, path: str | Path) -> None:
        arrs = {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrs)

    @classmethod
    def load(cls, path: str | Path) -> "CropBank":
        path = Path(path)
        try:
            z = np.load(path)
            return cls(**{f.name: (z[f.name] if f.name in z.files else None) for f in fields(cls)})
        except (OSError, KeyError, ValueError) as e:
            raise DataError(f"{path}: not a crop bank ({e})") from None
