"""Object symmetries as model-frame transforms (BOP ``models_info.json`` conventions).

Shared by the pose targets (:mod:`texpose.pose.objects`) and the metrics
(:mod:`texpose.eval`): a symmetric object's pose is only defined up to these.
"""
from __future__ import annotations

import numpy as np

from .rotations import axis_angle_to_matrix


def symmetry_transforms(symmetries_discrete: list[np.ndarray],
                        symmetries_continuous: list[tuple[np.ndarray, np.ndarray]],
                        diameter: float, max_sym_disc_step: float = 0.01) -> np.ndarray:
    """All symmetry transforms (S, 4, 4), identity first, as bop_toolkit's
    get_symmetry_transformations: continuous ones discretised so that a point at
    the model's radius moves by at most ``max_sym_disc_step`` x diameter per step."""
    disc = [np.eye(4)] + [np.asarray(s, dtype=np.float64).reshape(4, 4) for s in symmetries_discrete]
    cont = [np.eye(4)]
    for axis, offset in symmetries_continuous:
        axis = np.asarray(axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        offset = np.asarray(offset, dtype=np.float64)
        n = max(int(np.ceil(np.pi / max_sym_disc_step)), 1)  # step angle ~ 2 * step (radius = d / 2)
        for k in range(1, n):
            R = axis_angle_to_matrix(axis * (2 * np.pi * k / n))
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = -R @ offset + offset
            cont.append(T)
    out = [d @ c for d in disc for c in cont]
    return np.stack(out)
