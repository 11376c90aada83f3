"""The loop's report: metrics.json (before, after, gain; calibrated; per loop), the results CSVs,
ADD(-S) recall curves and before/after overlays, in OUT/report/ and copied to OUT/."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from ..data.io import write_image, write_json
from ..data.results import read_results
from .config import SelfSupConfig
from .pages import selfsup_page
from ..runinfo import config_key
from .stages import Done, Run

METRICS = ("add_s_recall", "proj2d_recall", "cm5deg5_recall", "auc_add_s", "ar")  # ar: BOP'19
SCHEME_NAMES = {"texpose": "TexPose", "pseudo": "pseudo-pose", "gt": "GT-fed", "cad": "CAD fine-tune"}
TOP_LEVEL = ("metrics.json", "results_syn.csv", "results_selfsup.csv", "results_syn_calibrated.csv",
             "results_selfsup_calibrated.csv", "recall_add_s.png")


def report(run: Run, ev0: Done, ev1: Done, loop_evs: list[Done], extra: dict) -> Done:
    """The report stage; ``loop_evs``: with several loops, every loop's evaluation (the last is ``ev1``)."""
    cfg = run.cfg
    key = {"syn": ev0.hash, "selfsup": ev1.hash, "scheme": cfg.scheme, "report": config_key(cfg.report),
           "out": str(Path(cfg.out).resolve())}
    if loop_evs:
        key["loops"] = [ev.hash for ev in loop_evs]

    def fn(d: Path) -> dict:
        evs = [ev.result for ev in loop_evs] or None
        metrics = write_metrics(cfg, ev0.result, ev1.result, extra, d, evs)
        write_curves(cfg, ev0.result, ev1.result, metrics, d, evs)
        write_overlays(run, read_results(ev0.result["results"]), read_results(ev1.result["results"]), d)
        out = Path(cfg.out)
        for f in TOP_LEVEL:
            if (d / f).is_file():
                shutil.copyfile(d / f, out / f)
        if (d / "overlays").is_dir():
            shutil.copytree(d / "overlays", out / "overlays", dirs_exist_ok=True)
        models = (extra.get("loops_detail") or [{}])[-1].get("texture_models", {})
        selfsup_page(out, metrics, models)
        return {"metrics": str(out / "metrics.json"), "mean_gain": metrics["gain"]["mean"],
                "html": str(out / "report.html")}
    return run.stage("report", key, fn)


def gain(a: dict, b: dict) -> dict:
    return {m: (b[m] - a[m]) if (a.get(m) is not None and b.get(m) is not None) else None for m in METRICS}


def _gains(m0: dict, m1: dict) -> dict:
    return {"per_object": {k: gain(m0["per_object"][k], v) for k, v in m1["per_object"].items()
                           if k in m0["per_object"]},
            "mean": gain(m0["mean"], m1["mean"])}


def write_metrics(cfg: SelfSupConfig, ev0: dict, ev1: dict, extra: dict, d: Path, loop_evs: list[dict] | None):
    """metrics.json and the results CSVs in ``d``; returns the metrics."""
    m0, m1 = ev0["metrics"], ev1["metrics"]
    metrics = {"scheme": cfg.scheme, "loops": cfg.loops, "train_images": len(cfg.train_images),
               "test_images": len(cfg.test_images), "syn": m0, "selfsup": m1, "gain": _gains(m0, m1), **extra}
    if "calibrated" in ev0 and "calibrated" in ev1:  # each model with its label-free depth factor
        c0, c1 = ev0["calibrated"], ev1["calibrated"]
        metrics["calibrated"] = {
            "syn": c0["metrics"], "selfsup": c1["metrics"],
            "gain": _gains(m0, c1["metrics"]),  # against (a) as it is
            "calibration": {"syn": c0["calibration"], "selfsup": c1["calibration"]}}
        shutil.copyfile(c0["results"], d / "results_syn_calibrated.csv")
        shutil.copyfile(c1["results"], d / "results_selfsup_calibrated.csv")
    if loop_evs:
        metrics["per_loop"] = [{"loop": L, "mean": ev["metrics"]["mean"], "per_object": ev["metrics"]["per_object"]}
                               for L, ev in enumerate(loop_evs, 1)]
    write_json(d / "metrics.json", metrics)
    shutil.copyfile(ev0["results"], d / "results_syn.csv")
    shutil.copyfile(ev1["results"], d / "results_selfsup.csv")
    return metrics


def write_curves(cfg: SelfSupConfig, ev0: dict, ev1: dict, metrics: dict, d: Path,
                 loop_evs: list[dict] | None) -> None:
    """recall_add_s.png: ADD(-S) recall over the threshold of every object, model and loop."""
    from ..eval.plots import plot_recall_curves

    name = SCHEME_NAMES[cfg.scheme]
    runs = [("syn", ev0), (name, ev1)] if not loop_evs else \
        [("syn", ev0)] + [(f"{name} loop {L}", ev) for L, ev in enumerate(loop_evs, 1)]
    if "calibrated" in metrics:
        runs.append((f"{name} + depth calibration", ev1["calibrated"]))
    curves = {}
    for k in ev1["metrics"]["per_object"]:
        for tag, ev in runs:
            if k in ev["curves"]:
                th, r = ev["curves"][k]
                curves[f"obj {k} {tag}"] = (np.asarray(th), np.asarray(r))
    if curves:
        plot_recall_curves(curves, d / "recall_add_s.png")


def zoom_on(gts: list, casters: dict, K: np.ndarray, size: int = 256):
    """Square crop (ZoomCrop) around the union of the GT objects' projected boxes, 2x padded;
    the whole frame's centre square when there is none."""
    from ..geometry.camera import ZoomCrop, crop_from_bbox
    from ..pose.synth import projected_bbox

    boxes = np.array([projected_bbox(casters[g.obj_id].mesh, g.T_m2c, K) for g in gts], float).reshape(-1, 4)
    boxes = boxes[boxes[:, 2] > 0]
    if not len(boxes):
        return ZoomCrop(center=(K[0, 2], K[1, 2]), scale=2 * K[1, 2], out_size=size)
    x0, y0 = boxes[:, :2].min(0)
    x1, y1 = (boxes[:, :2] + boxes[:, 2:]).max(0)
    return crop_from_bbox([x0, y0, x1 - x0, y1 - y0], size, pad_scale=2.0)


def write_overlays(run: Run, before: list, after: list, d: Path) -> None:
    """overlays/IM.png (GT green; synthetic-only red | self-supervised blue) of ``report.overlay_frames``
    test images, and grid_before_after.png of their zoomed crops."""
    import cv2

    from ..eval.overlay import BLUE, GREEN, RED, pose_overlay, tile
    from ..geometry.mesh import load_mesh
    from ..geometry.raycast import MeshRaycaster

    cfg, scene = run.cfg, run.ds.scene(run.cfg.scene_id, run.cfg.split)
    ims = sorted(cfg.test_images)
    pick = [ims[i] for i in np.linspace(0, len(ims) - 1, min(cfg.report.overlay_frames, len(ims))).round().astype(int)]
    casters = {oid: MeshRaycaster(load_mesh(run.ds.model_path(oid))) for oid in cfg.obj_ids}
    label_after = f"{SCHEME_NAMES[cfg.scheme]} (loop {cfg.loops})"
    tiles = []
    for im in dict.fromkeys(pick):
        rgb, K = scene.rgb(im), scene.camera(im).cam_K
        gts = [g for g in scene.gt.get(im, []) if g.obj_id in casters]
        zoom = zoom_on(gts, casters, K)  # the objects are small in a 640x480 LM-O frame
        row = []
        for ests, col, label in ((before, RED, "synthetic-only"), (after, BLUE, label_after)):
            items = [(casters[g.obj_id], g.T_m2c, GREEN) for g in gts] + \
                [(casters[e.obj_id], e.T_m2c, col) for e in ests if e.im_id == im and e.obj_id in casters]
            img = pose_overlay(rgb, K, items)
            cv2.putText(img, f"im {im}: {label}; GT green", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, col, 2,
                        cv2.LINE_AA)
            row.append(img)
            z = pose_overlay(zoom.warp(rgb), zoom.K(K), items)
            cv2.putText(z, f"im {im}: {label}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, col, 1, cv2.LINE_AA)
            tiles.append(z)
        write_image(d / "overlays" / f"{im:06d}.png", np.concatenate(row, 1))
    if tiles:
        write_image(d / "overlays" / "grid_before_after.png", tile(tiles, cols=2))
