"""Contact sheet of a BOP dataset: a grid of images with the visible-mask
outline of every instance and the axes of its pose (x red, y green, z blue)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..data.bop import read_scene_camera, read_scene_gt, read_scene_gt_info
from ..data.io import DataError, read_mask, read_rgb, write_image
from ..geometry.camera import project

PALETTE = [(255, 64, 64), (64, 255, 64), (64, 160, 255), (255, 220, 0), (255, 0, 255), (0, 255, 255),
           (255, 128, 0), (160, 64, 255)]


def _scene_dirs(root: Path) -> list[Path]:
    if (root / "scene_gt.json").is_file():
        return [root]
    dirs = sorted(p.parent for p in root.glob("*/*/scene_gt.json"))
    dirs += sorted(p.parent for p in root.glob("*/scene_gt.json"))
    if not dirs:
        raise DataError(f"{root}: no BOP scene (scene_gt.json) found")
    return dirs


def annotate(rgb: np.ndarray, masks: list[np.ndarray], T_list: list[np.ndarray], cam_K: np.ndarray,
             axis_mm: list[float]) -> np.ndarray:
    """Draw mask outlines and pose axes on a copy of ``rgb`` (H, W, 3) uint8."""
    out = rgb.copy()
    for k, (m, T) in enumerate(zip(masks, T_list)):
        col = PALETTE[k % len(PALETTE)]
        cnts, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, cnts, -1, col, 1)
        L = axis_mm[k]
        pts = np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]], dtype=np.float64)
        pc = pts @ T[:3, :3].T + T[:3, 3]
        if (pc[:, 2] <= 1e-6).any():
            continue
        uv = project(pc, cam_K)
        o = tuple(int(round(x)) for x in uv[0])
        for j, c in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
            cv2.line(out, o, tuple(int(round(x)) for x in uv[j + 1]), c, 1, cv2.LINE_AA)
    return out


def contact_sheet(dataset: str | Path, out_png: str | Path, max_images: int = 16, cols: int = 4,
                  tile: int = 192) -> Path:
    """Write a PNG grid of up to ``max_images`` annotated images of ``dataset``
    (a BOP root, split folder or scene folder)."""
    root = Path(dataset)
    tiles = []
    for sd in _scene_dirs(root):
        gts, cams = read_scene_gt(sd / "scene_gt.json"), read_scene_camera(sd / "scene_camera.json")
        infos = read_scene_gt_info(sd / "scene_gt_info.json") if (sd / "scene_gt_info.json").is_file() else {}
        for im in sorted(gts):
            if len(tiles) >= max_images:
                break
            rgbs = [p for p in (sd / "rgb").glob(f"{im:06d}.*")]
            if not rgbs:
                continue
            rgb = read_rgb(rgbs[0])
            masks, Ts, axes = [], [], []
            K = cams[im].cam_K
            for k, g in enumerate(gts[im]):
                mp = sd / "mask_visib" / f"{im:06d}_{k:06d}.png"
                masks.append(read_mask(mp) if mp.is_file() else np.zeros(rgb.shape[:2], bool))
                Ts.append(g.T_m2c)
                box = infos[im][k].bbox_obj if im in infos else [0, 0, 40, 40]
                axes.append(0.35 * max(box[2], box[3], 8) * g.T_m2c[2, 3] / K[0, 0])
            img = annotate(rgb, masks, Ts, K, axes)
            s = tile / max(img.shape[:2])
            img = cv2.resize(img, (max(1, int(img.shape[1] * s)), max(1, int(img.shape[0] * s))),
                             interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_NEAREST)
            canvas = np.zeros((tile, tile, 3), np.uint8)
            canvas[:img.shape[0], :img.shape[1]] = img
            cv2.putText(canvas, f"{sd.name}/{im}", (3, tile - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                        (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(canvas)
    if not tiles:
        raise DataError(f"{root}: no images with rgb/ found")
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.zeros((rows * tile, min(cols, len(tiles)) * tile, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = t
    write_image(out_png, sheet)
    return Path(out_png)
