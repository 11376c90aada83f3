"""Does the pose estimator fit its own training crops? (issue 38: a model is compute-bound only if it fits
its training distribution, or its learning curve still rises at the budget).

    python benchmarks/pose_fit.py RUN_DIR [--n 150]

RUN_DIR: a train-pose folder (checkpoint.pt + its cached synth_crops_*.npz). Per object: ADD(-S) and median
rotation error on ``--n`` of its training crops and on as many new ray-cast crops of the same recipe
(seed 10000: none of the training crops), both in the crops' own camera with the model's default pose
(benchmarks/pose.py's sim_eval: procedural backgrounds, no colour jitter).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
LMO = (REPO / ".." / "shared" / "data" / "lmo").resolve()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run")
    ap.add_argument("--n", type=int, default=150)
    ap.add_argument("--dataset", default=str(LMO))
    args = ap.parse_args(argv)
    import tempfile
    from dataclasses import fields

    import torch
    from pose import sim_eval

    from texpose.data.bop import BopDataset
    from texpose.pose.bank import CropBank
    from texpose.pose.run import load_objects, synth_config_for
    from texpose.pose.synth import SynthConfig, synth_bank
    from texpose.pose.train import load_checkpoint, select_objects

    run = Path(args.run)
    ck = load_checkpoint(run / "checkpoint.pt")
    cfg = ck["config"]
    ds = BopDataset(args.dataset)
    objs, casters = load_objects(ds, ck["obj_ids"])
    bank = CropBank.load(next(run.glob("synth_crops_*.npz")))
    n_per = len(bank) // len(objs)
    extra = {"supersample": cfg["supersample"]} if "supersample" in {f.name for f in fields(SynthConfig)} else {}
    synth = synth_config_for(ds, views=cfg["views"], depth_mm=tuple(cfg["depth_mm"]), **extra)
    mode = "hybrid" if ck["model_config"]["patch_pnp"] else "pnp"
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (o, c) in enumerate(zip(objs, casters)):
            sub = Path(tmp) / f"obj_{o.obj_id}.pt"
            torch.save(select_objects(ck, [o.obj_id]), sub)
            rows = np.arange(i * n_per, i * n_per + min(args.n, n_per))
            train = CropBank(**{f.name: (None if getattr(bank, f.name) is None else getattr(bank, f.name)[rows])
                                for f in fields(CropBank)})
            train.obj_index[:] = 0
            held = synth_bank([c.mesh], [o.syms], args.n, train.rgb.shape[1], 10_000, synth, progress=False)
            out[o.obj_id] = {"train": sim_eval(sub, train, o, c.mesh.vertices, mode),
                             "heldout": sim_eval(sub, held, o, c.mesh.vertices, mode)}
    for oid, r in out.items():
        print(f"object {oid}: training crops ADD(-S) {100 * r['train']['add_s_recall']:.1f} % / "
              f"{r['train']['median_re_deg']:.1f} deg; held-out crops {100 * r['heldout']['add_s_recall']:.1f} % / "
              f"{r['heldout']['median_re_deg']:.1f} deg")
    (run / "fit.json").write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
