"""Which pose to take from the estimator's outputs, measured on finished self-supervision runs.

    python benchmarks/pose_modes.py runs/s13/duck_s1 runs/s14/cat_s1 [...] [--threads 2]

Each argument is a `texpose selfsup` OUT folder, or a folder above one (see error_sources.py).
Both models of a run, (a) the pretrained one and (b) the last loop's fine-tuned one, predict the
run's test images again, with the run's boxes, in each pose mode:

- pnp: PnP-RANSAC on the predicted coordinate maps;
- head: the Patch-PnP head (allocentric rotation, scale-invariant translation);
- hybrid: PnP's rotation, the head's translation (the loop's default, the baseline of the ratios);
- fused: the hybrid moved along its ray to the geometric mean of PnP's and the head's depths. If the
  two depth errors were independent, their mean would halve the error's variance.

Prints ADD(-S) recall, the median per-image depth error |log(z_pred / z_gt)| and the correlation
of PnP's and the head's log depth errors, and each mode's mean recall as a ratio to the hybrid's.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

MODES = ("pnp", "head", "hybrid", "fused")


def box_seed(cfg: dict) -> int:
    """The run's seed of the jittered GT boxes (predict.box_seed; box_seed in runs of the flat config)."""
    return cfg.get("predict", {}).get("box_seed", cfg.get("box_seed", 0))


def checkpoints(run: Path, cfg: dict) -> dict[str, Path]:
    """(a) and (b)'s checkpoints of a finished run."""
    cks = {"(a)": Path(cfg["pose_model"]) if cfg.get("pose_model") else run / "pretrain" / "checkpoint.pt",
           "(b)": run / f"loop{cfg.get('loops', 1)}" / "finetune" / "checkpoint.pt"}
    for tag, ck in cks.items():
        if not ck.is_file():
            raise SystemExit(f"{run}: no checkpoint for {tag} at {ck}")
    return cks


def fuse(hybrid, pnp):
    """The hybrid estimate (PoseEstimate) moved along its ray to sqrt(z_hybrid * z_pnp)."""
    T = hybrid.T_m2c.copy()
    T[:3, 3] *= np.sqrt(pnp.T_m2c[2, 3] / T[2, 3])
    return replace(hybrid, T_m2c=T)


def run_rows(run: Path, work: Path) -> list[dict]:
    from texpose.data.bop import BopDataset
    from texpose.data.results import read_results
    from texpose.eval.evaluate import EvalConfig, evaluate
    from texpose.pose.predict import predict_dataset

    cfg = json.loads((run / "run_info_selfsup.json").read_text())["config"]
    ds = BopDataset(cfg["dataset"])
    split, sid = cfg.get("split", "test"), cfg["scene_id"]
    scene = ds.scene(sid, split)
    rows = []
    for tag, ck in checkpoints(run, cfg).items():
        est = {}
        for mode in ("pnp", "head", "hybrid"):
            path = predict_dataset(ck, ds, [sid], work / tag / mode, split, None, list(cfg["test_images"]),
                                   list(cfg["obj_ids"]), box_seed(cfg), "cpu", mode, progress=False)
            est[mode] = {(e.im_id, e.obj_id): e for e in read_results(path)}
        # LM-O has one instance per object and image, so (image, object) names an estimate
        est["fused"] = {k: fuse(e, est["pnp"][k]) if k in est["pnp"] else e for k, e in est["hybrid"].items()}
        for oid in cfg["obj_ids"]:
            ecfg = EvalConfig(split=split, scene_ids=[sid], im_ids=list(cfg["test_images"]), obj_ids=[oid])
            z_gt = {im: g.T_m2c[2, 3] for im in cfg["test_images"] for g in scene.gt[im] if g.obj_id == oid}
            log_z = {m: {im: np.log(e.T_m2c[2, 3] / z_gt[im]) for (im, o), e in est[m].items()
                         if o == oid and im in z_gt} for m in MODES}
            both = sorted(set(log_z["pnp"]) & set(log_z["head"]))
            corr = float(np.corrcoef([log_z["pnp"][i] for i in both], [log_z["head"][i] for i in both])[0, 1]) \
                if len(both) > 2 else float("nan")
            for m in MODES:
                ests = [e for (_, o), e in est[m].items() if o == oid]
                rep = evaluate(ds, ests, ecfg).per_object[oid]
                rows.append({"run": str(run), "obj_id": oid, "method": tag, "mode": m, "n": rep["n"],
                             "add_s": rep["add_s_recall"],
                             "depth_error": float(np.median(np.abs(list(log_z[m].values())))),
                             "corr": corr})
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["**ADD(-S) recall % and median depth error per pose mode**", "",
             "| run | object | method | " + " | ".join(MODES) + " | corr(PnP, head) depth errors |",
             "|" + "---|" * (4 + len(MODES))]
    keys = list(dict.fromkeys((r["run"], r["obj_id"], r["method"]) for r in rows))
    for run, oid, tag in keys:
        sel = {r["mode"]: r for r in rows if (r["run"], r["obj_id"], r["method"]) == (run, oid, tag)}
        lines.append(f"| {run} | {oid} | {tag} | "
                     + " | ".join(f"{100 * sel[m]['add_s']:.1f} ({100 * sel[m]['depth_error']:.1f} %)" for m in MODES)
                     + f" | {sel['pnp']['corr']:.2f} |")
    for tag in dict.fromkeys(r["method"] for r in rows):
        mean = {m: np.mean([r["add_s"] for r in rows if r["method"] == tag and r["mode"] == m]) for m in MODES}
        err = {m: np.mean([r["depth_error"] for r in rows if r["method"] == tag and r["mode"] == m]) for m in MODES}
        n = sum(1 for k in keys if k[2] == tag)
        lines.append(f"| mean of {n} | | {tag} | "
                     + " | ".join(f"{100 * mean[m]:.1f} ({100 * err[m]:.1f} %)" for m in MODES) + " | |")
        lines.append(f"| ratio to hybrid | | {tag} | "
                     + " | ".join(f"{mean[m] / mean['hybrid']:.2f}" if mean["hybrid"] > 0 else "-" for m in MODES)
                     + " | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    from error_sources import find_runs

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="selfsup OUT folders (or folders above them)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    rows = []
    with tempfile.TemporaryDirectory(prefix="pose_modes_") as tmp:
        for i, run in enumerate(run for a in args.runs for run in find_runs(a)):
            rows += run_rows(run, Path(tmp) / str(i))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
