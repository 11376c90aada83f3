"""The selfsup demo's estimator (a) on its own training distribution, on the same crops with the true
texture, and on the demo's photos: which gap holds it back (issue 42).

    python benchmarks/selfsup_demo_estimator.py [--out runs/selfsup_demo] [--seed 0] [--objects 1]
                                                [--crops 200] [--threads 2]

Runs (or reuses: the same cache as ``texpose selfsup --out OUT``) the demo's photos and its pose
pretraining, then scores that model, per object, in the jittered GT boxes where there are photos:
(1) ``--crops`` new ray-cast crops of the CAD colours (seed 10000, none of the training crops: the
    training distribution itself, without its augmentation);
(2) the same crops (same poses, backgrounds and light) of the *true* texture: the texture gap alone;
(3) the demo's test photos (Blender, true texture, clutter): what (a) of the demo's table measures.
ADD(-S), median rotation error, median depth error; OUT/estimator/summary.json and a figure,
OUT/estimator/crops.png: training crops (CAD) | the same with the true texture | photo crops.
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


def photo_crops(ds, oid: int, im_ids: list[int], S: int, n: int) -> np.ndarray:
    """(n, S, S, 3) uint8 input crops of the first ``n`` test photos in their jittered GT boxes (as predict
    cuts them: 1.5 x the box, area-filtered)."""
    from texpose.pose.crops import input_and_output_crops
    from texpose.pose.predict import gt_detections

    scene = ds.scene(0, "test")
    dets = gt_detections(scene, [oid], im_ids[:n])[:n]
    return np.stack([input_and_output_crops(d.bbox, S)[0].warp(scene.rgb(d.im_id), antialias=True) for d in dets])


def figure(rows: list[np.ndarray], labels: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(len(r) for r in rows)
    fig, axs = plt.subplots(len(rows), n, figsize=(1.3 * n, 1.45 * len(rows)), dpi=110, squeeze=False)
    for i, (r, lab) in enumerate(zip(rows, labels)):
        for j in range(n):
            axs[i, j].imshow(r[j])
            axs[i, j].set_xticks([])
            axs[i, j].set_yticks([])
        axs[i, 0].set_ylabel(lab, fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO / "runs" / "selfsup_demo"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", type=int, default=1)
    ap.add_argument("--crops", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)

    from pose import sim_eval

    from texpose.data.bop import BopDataset
    from texpose.geometry.mesh import load_mesh
    from texpose.pipeline import stages as S
    from texpose.pipeline.loop import open_run
    from texpose.pipeline.selfsup_demo import SelfSupDemoConfig, loop_config, make_demo_data
    from texpose.pose.predict import PosePredictor
    from texpose.pose.run import load_objects, training_synth_config
    from texpose.pose.synth import synth_bank
    from texpose.pose.train import load_checkpoint
    from texpose.runinfo import set_threads

    set_threads(a.threads)
    cfg = SelfSupDemoConfig(out=a.out, seed=a.seed, objects=a.objects, threads=a.threads)
    out = Path(cfg.out)
    data = make_demo_data(cfg, out)
    run = open_run(loop_config(cfg, data, "texpose", out / "texpose"))
    bx = S.boxes(run, S.detector(run))
    pre = S.pretrain(run, S.cad_renders(run))
    ev_a = S.evaluation(run, "syn", pre, bx).result  # (a) on the photos, as the demo's table has it
    ds = BopDataset(data.root)
    ck = load_checkpoint(pre.result["checkpoint"])
    size = ck["model_config"]["input_size"]
    mode = "hybrid" if ck["model_config"]["patch_pnp"] else "pnp"
    synth = training_synth_config(ds, cfg.pose)  # the training crops' own recipe
    pred = PosePredictor(pre.result["checkpoint"], mode=mode)
    res, rows = {"crops": a.crops, "mode": mode, "per_object": {}}, []
    (out / "estimator").mkdir(parents=True, exist_ok=True)
    for o, c in zip(*load_objects(ds, cfg.obj_ids)):
        true = load_mesh(data.true_models[o.obj_id])
        banks = {"cad": synth_bank([c.mesh], [o.syms], a.crops, size, 10_000, synth, progress=False),
                 "true": synth_bank([true], [o.syms], a.crops, size, 10_000, synth, progress=False)}
        res["per_object"][str(o.obj_id)] = {k: sim_eval(pred.model, b, o, c.mesh.vertices, mode, c,
                                                        obj_index=pred.index[o.obj_id]) for k, b in banks.items()}
        rows += [banks["cad"].rgb[:10], banks["true"].rgb[:10],
                 photo_crops(ds, o.obj_id, data.test[o.obj_id], size, 10)]
    res["photos_a"] = ev_a.get("table")
    labels = [f"{t}, obj {k}" for k in res["per_object"] for t in ("ray-cast CAD", "ray-cast true", "photos")]
    figure(rows, labels, out / "estimator" / "crops.png")
    (out / "estimator" / "summary.json").write_text(json.dumps(res, indent=1, default=float))
    for k, r in res["per_object"].items():
        for name, v in r.items():
            sil = v.get("silhouette", v)
            print(f"obj {k}, ray-cast {name}: ADD(-S) {100 * sil['add_s_recall']:.1f} %, median rotation "
                  f"{sil['median_re_deg']:.1f} deg, depth {100 * sil['median_depth_error']:.2f} % ({a.crops} crops)")
    print(f"(a) on the test photos:\n{res['photos_a']}")
    print(f"wrote {out / 'estimator'}/summary.json, crops.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
