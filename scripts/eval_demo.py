"""Evaluation demo on the real LM-O data: perturb the GT poses by known amounts, write a
BOP results CSV, evaluate it with `texpose eval`, and draw pose overlays.

    python scripts/eval_demo.py [--dataset ../shared/data/lmo] [--out runs/eval_demo]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from texpose.cli import main as texpose
    from texpose.data import BopDataset, PoseEstimate, write_results
    from texpose.geometry import perturb_pose
    from texpose.runinfo import write_run_info

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default=str(REPO / ".." / "shared" / "data" / "lmo"))
    ap.add_argument("--out", default=str(REPO / "runs" / "eval_demo"))
    ap.add_argument("--rot-deg", type=float, default=5.0)
    ap.add_argument("--lateral-mm", type=float, default=5.0)
    ap.add_argument("--depth-frac", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    out = Path(a.out)
    ds = BopDataset(a.dataset)
    scene = ds.scene(2)
    rng = np.random.default_rng(a.seed)
    ests = [PoseEstimate(2, im, g.obj_id, 1.0, perturb_pose(g.T_m2c, rng, a.rot_deg, a.lateral_mm, a.depth_frac))
            for im in scene.image_ids for g in scene.gt[im]]
    write_results(out / "results_perturbed.csv", ests)
    write_run_info(out, "eval_demo", vars(a), a.seed)
    rc = texpose(["eval", "--dataset", a.dataset, "--results", str(out / "results_perturbed.csv"),
                  "--out", str(out / "metrics.json"), "--curves", str(out / "recall_curves.png")])
    rc |= texpose(["overlay", "--dataset", a.dataset, "--results", str(out / "results_perturbed.csv"),
                   "--scene-id", "2", "--images", ",".join(map(str, scene.image_ids[:6])), "--out", str(out / "overlays")])
    return rc


if __name__ == "__main__":
    sys.exit(main())
