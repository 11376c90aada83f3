"""Training crops from a BOP dataset with ground truth (e.g. `texpose render` output).

Per annotated instance of the wanted objects (visib_fract >= min_visib), a few
zoomed crops with dynamic zoom-in jitter of bbox_obj; xyz targets are ray cast
exactly at the output-grid pixel centres at the GT pose (symmetry-aware), the
visible mask is mask_visib/ resampled (nearest) onto that grid and intersected with
the ray-cast silhouette. The image background is real, so ``fg`` is None (no
background replacement; colour, blur and noise still apply).
"""
from __future__ import annotations

import numpy as np
from tqdm import tqdm

from ..data.bop import BopDataset
from ..data.io import DataError
from ..geometry.raycast import MeshRaycaster
from .bank import CropBank
from .crops import input_and_output_crops, jitter_bbox, symmetric_equivalent, warp_mask, xyz_targets
from .objects import ObjectModel
from .synth import projected_bbox


def bop_crops(dataset: BopDataset, scene_ids: list[int], objects: list[ObjectModel], casters: list[MeshRaycaster],
              input_size: int, rng: np.random.Generator, split: str = "train_pbr", crops_per_instance: int = 2,
              min_visib: float = 0.1, zoom_shift: float = 0.25, zoom_scale: float = 0.25, pad_scale: float = 1.5,
              max_images: int | None = None, progress: bool = True) -> CropBank:
    """Crop bank of the annotated instances of ``objects`` in the given scenes."""
    index = {o.obj_id: i for i, o in enumerate(objects)}
    recs: dict[str, list] = {k: [] for k in ("rgb", "mask_visib", "mask", "xyz", "K_crop", "T_m2c", "obj_index")}
    for sid in scene_ids:
        scene = dataset.scene(sid, split)
        ims = sorted(scene.gt)[:max_images] if max_images else sorted(scene.gt)
        for im in tqdm(ims, desc=f"crops of {split}/{sid:06d}", disable=not progress, leave=False):
            gts = scene.gt[im]
            infos = scene.gt_info.get(im) if scene.gt_info else None
            todo = [(k, g) for k, g in enumerate(gts) if g.obj_id in index
                    and (infos is None or infos[k].visib_fract >= min_visib)]
            if not todo:
                continue
            rgb = scene.rgb(im)
            K = scene.camera(im).cam_K
            for k, g in todo:
                i = index[g.obj_id]
                ob, caster = objects[i], casters[i]
                mpath = scene.path / "mask_visib" / f"{im:06d}_{k:06d}.png"
                vis_full = scene.mask(im, k) if mpath.is_file() else None
                box = infos[k].bbox_obj if infos is not None else projected_bbox(caster.mesh, g.T_m2c, K)
                if box[2] <= 0:
                    continue
                for _ in range(crops_per_instance):
                    c_in, c_out = input_and_output_crops(jitter_bbox(box, rng, zoom_shift, zoom_scale),
                                                         input_size, pad_scale)
                    hit, xyz = xyz_targets(caster, g.T_m2c, K, c_out, ob.nocs, ob.syms)
                    vis = hit & warp_mask(vis_full, c_out) if vis_full is not None else hit
                    recs["rgb"].append(c_in.warp(rgb, antialias=True))
                    recs["mask_visib"].append(vis)
                    recs["mask"].append(hit)
                    recs["xyz"].append(xyz)
                    recs["K_crop"].append(c_in.K(K))
                    recs["T_m2c"].append(symmetric_equivalent(g.T_m2c, ob.syms)[0])
                    recs["obj_index"].append(i)
    if not recs["rgb"]:
        raise DataError(f"{dataset.root}/{split}: no annotated instance of objects {sorted(index)} "
                        f"with visib_fract >= {min_visib} in scenes {scene_ids}")
    return CropBank(fg=None, **{k: np.stack(v) for k, v in recs.items()})
