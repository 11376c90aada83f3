"""Pose refinement in texture learning with masks that come from the photo: the silhouette term's weight.

    python benchmarks/refine_silhouette.py [--weights 0,0.1,1,10] [--noise 2,1.5,0.003] [--iters 200]

A synthetic object (an ellipsoid painted with sharp colour bands; its CAD grey) seen in 13 views at poses
perturbed by exactly ``--noise`` (deg, lateral mm, depth fraction); the texture is learned with per-view pose
refinement (no adversarial or regularisation loss) from masks z-buffered at the noisy poses (they follow
the refined poses: the default of pose-derived masks) and from the true silhouettes (the photo's masks: they
stay), with the silhouette term at each weight (texpose.texture.poses.silhouette_loss; guard off). Prints the
median rotation (deg) and translation (mm) error of the refined training poses against the truth.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from texpose.geometry.camera import make_K  # noqa: E402
from texpose.geometry.mesh import Mesh  # noqa: E402
from texpose.geometry.raycast import MeshRaycaster  # noqa: E402
from texpose.geometry.rotations import perturb_pose, random_rotations, rotation_error_deg  # noqa: E402
from texpose.texture.config import RefineConfig, TextureConfig  # noqa: E402
from texpose.texture.data import TextureDataset  # noqa: E402
from texpose.texture.field import FieldConfig  # noqa: E402
from texpose.texture.trainer import PretrainConfig, TextureTrainer, pretrain_geometry  # noqa: E402

H, W = 120, 160
K = make_K(300.0, 300.0, 79.5, 59.5)


def scene(noise: tuple[float, float, float], seed: int = 3):
    tm = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    tm.vertices[:, 2] *= 0.8  # not rotation symmetric
    V, F, N = np.asarray(tm.vertices, float), np.asarray(tm.faces), np.asarray(tm.vertex_normals, float)
    sharp = np.clip(np.stack([0.5 + 0.45 * np.tanh(3 * np.sin(V[:, 0] / 5.0)), 0.5 + 0.45 * np.sin(V[:, 1] / 4.0 + 1),
                              0.5 + 0.45 * np.cos(V[:, 2] / 6.0)], 1), 0, 1).astype(np.float32)
    real, cad = Mesh(V, F, N, sharp), Mesh(V, F, N, np.full_like(sharp, 0.5))
    caster, rng = MeshRaycaster(real), np.random.default_rng(seed)
    imgs, T_gt = [], []
    for R in random_rotations(rng, 13):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, [rng.uniform(-8, 8), rng.uniform(-8, 8), 400.0]
        gb = caster.render(T, K, H, W, with_color=True)
        img = np.where(gb.hit[..., None], gb.color, np.array([0.2, 0.3, 0.25], np.float32))
        imgs.append((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8))
        T_gt.append(T)
    T_in = [perturb_pose(T, rng, *noise, exact=True) for T in T_gt]
    return cad, imgs, T_gt, T_in


def errors(Ts, T_gt) -> tuple[float, float]:
    re = [rotation_error_deg(a[None, :3, :3], b[None, :3, :3])[0] for a, b in zip(Ts, T_gt)]
    return float(np.median(re)), float(np.median([np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(Ts, T_gt)]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="0,0.1,1,10")
    ap.add_argument("--noise", default="2,1.5,0.003")
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cad, imgs, T_gt, T_in = scene(tuple(float(x) for x in args.noise.split(",")))
    pre = pretrain_geometry(cad, PretrainConfig(iters=250, rays=768, n_views=24, view_size=40, progress=False,
                                                field=FieldConfig(geo_depth=4, geo_width=64, geo_skip=2, head_depth=2,
                                                                  head_width=64)))
    cc = MeshRaycaster(cad)
    print(f"input: {errors(T_in, T_gt)[0]:.2f} deg / {errors(T_in, T_gt)[1]:.2f} mm")
    print("| masks | w_silhouette | rotation (deg) | translation (mm) |\n|---|---|---|---|")
    runs = [("from the poses", 0.0)] + [("from the photo", float(w)) for w in args.weights.split(",")]
    for name, w in runs:
        photo = name == "from the photo"
        views = [TextureDataset.make_view(i, imgs[i], K, T_in[i], cc,
                                          cc.render(T_gt[i], K, H, W, with_color=False).hit if photo else None, 64)
                 for i in range(len(imgs))]
        ds = TextureDataset(views, cad, cc, 64, masks_from_poses=not photo)
        cfg = TextureConfig(iters=args.iters, batch_images=6, pixel_rays=256, use_adv=False, use_reg=False,
                            progress=False, ckpt_every=0, refine=RefineConfig(enabled=True, w_silhouette=w, guard=False))
        tr = TextureTrainer(pre, ds, cfg)
        tr.train(resume=False)
        re, te = errors(tr.refined_poses(), T_gt)
        print(f"| {name} | {w:g} | {re:.2f} | {te:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
