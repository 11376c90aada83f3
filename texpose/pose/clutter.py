"""Clutter backgrounds: ray-cast images of other CAD models piled in front of photo backgrounds.

Why: on LM-O the estimator's depth error rises from 0.4 % (the object ray cast at its GT pose over a plain
photo background) to 5.6 % (the same ray-cast object over the photo's own surroundings: other objects at the
same scale, hard edges; benchmarks/pose_gap.py). The bundled HDRIs are distant, soft panoramas; GDR-Net
trains over VOC photos for the same reason (cluttered real scenes). Here the clutter is made from the
dataset's other models, at the target's distances, so that windows of it look like a table of objects.
"""
from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from ..geometry.conventions import make_T
from ..geometry.raycast import MeshRaycaster
from ..geometry.rotations import random_rotations
from .synth import camera_side_light, lambert


def clutter_images(casters: list[MeshRaycaster], n: int, size: int, focal: float, depth_mm: tuple[float, float],
                   rng: np.random.Generator, base: np.ndarray, objects: tuple[int, int] = (3, 8),
                   progress: bool = False) -> np.ndarray:
    """``n`` (size, size, 3) uint8 images: between ``objects`` models (random casters, rotations uniform, at
    depths in ``depth_mm``, centres anywhere in the image) z-buffered, Lambert shaded with one random light
    and ambient term per image, in front of ``base`` (n, size, size, 3) float in [0, 1].
    A camera of focal ``focal`` px: a model looks as large as it does in the dataset's photos."""
    if not casters:
        raise ValueError("clutter needs at least one model")
    K = np.array([[focal, 0.0, size / 2 - 0.5], [0.0, focal, size / 2 - 0.5], [0.0, 0.0, 1.0]])
    out = np.empty((n, size, size, 3), np.uint8)
    for i in tqdm(range(n), desc="clutter backgrounds", disable=not progress, leave=False):
        depth = np.full((size, size), np.inf)
        img = base[i].astype(np.float64).copy()
        light, amb = camera_side_light(rng), rng.uniform(0.35, 0.8)
        for _ in range(int(rng.integers(objects[0], objects[1] + 1))):
            c = casters[int(rng.integers(len(casters)))]
            z = rng.uniform(*depth_mm)
            u, v = rng.uniform(0, size, size=2)
            t = z * np.array([(u - K[0, 2]) / focal, (v - K[1, 2]) / focal, 1.0])
            gb = c.render(make_T(random_rotations(rng, 1)[0], t), K, size, size, with_color=True)
            near = gb.hit & (gb.depth < depth)
            if not near.any():
                continue
            shade = amb + (1 - amb) * lambert(gb.normal_c[near], light)
            col = np.asarray(gb.color[near], np.float64)
            if rng.uniform() < 0.3:  # recoloured now and then: the clutter is not only the dataset's colours
                col = col * rng.uniform(0.4, 1.6, size=3)
            img[near] = np.clip(col * shade[:, None], 0, 1)
            depth[near] = gb.depth[near]
        out[i] = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    return out


def clutter_tensor(images: np.ndarray) -> torch.Tensor:
    """(n, H, W, 3) uint8 -> (n, 3, H, W) float in [0, 1], the Augmenter's photo pool."""
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255.0)
