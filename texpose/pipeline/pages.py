"""The report.html pages of the runs (texpose.report.html): a bake (``texpose bake`` /
scripts/bake_texture.py), the demo, and the self-supervision loop (``texpose selfsup``)."""
from __future__ import annotations

import shutil
from pathlib import Path

from ..report.html import Page, Table, write_report

CAPTIONS = {
    "side_by_side.png": "held-out views: photo | ground truth texture | CAD colours | learned (baked)",
    "preview_real_cad_field_baked.png": "training views: photo | CAD colours | texture field | baked atlas",
    "recall_add_s.png": "ADD(-S) recall over the threshold, before and after self-supervision",
    "overlays/grid_before_after.png": "test images: GT (green), synthetic-only (red), self-supervised (blue)",
    "field/texture_losses.png": "texture learning losses", "field/pretrain_losses.png": "geometry pretraining losses",
}
METRIC_NAMES = {"add_s_recall": "ADD(-S)", "proj2d_recall": "proj-2D", "cm5deg5_recall": "5cm5deg",
                "auc_add_s": "AUC ADD(-S)", "ar": "BOP AR"}


def _figures(out: Path) -> list[tuple[str, str]]:
    """Every known figure present in ``out`` (and its baked/ folder), then the other PNGs of ``out``."""
    figs = [(pre + rel, cap) for rel, cap in CAPTIONS.items() for pre in ("", "baked/") if (out / pre / rel).is_file()]
    known = {r for r, _ in figs}
    for pre in ("", "baked/"):
        for p in sorted((out / pre).glob("*.png")):
            if pre + p.name not in known:
                cap = "the baked texture atlas" if p.stem.startswith("obj_") else p.stem.replace("_", " ")
                figs.append((pre + p.name, cap))
    return figs


def _configs(out: Path) -> list[str]:
    return [p.relative_to(out).as_posix() for pat in ("run_info*.json", "baked/run_info*.json")
            for p in sorted(out.glob(pat))]


def bake_page(out: Path, report: dict) -> Path:
    """OUT/report.html of a learn-and-bake run."""
    oid = int(report["obj_id"])
    psnr = report.get("psnr_train_views_db") or {}
    rows = [[k.replace("_", " "), v if v is not None else float("nan")] for k, v in psnr.items()]
    tables = [Table("training views, masked PSNR (dB)", ["render", "PSNR"], rows, report.get("psnr_note", ""))]
    ref = report.get("pose_refinement") or {}
    if ref.get("enabled"):
        tables.append(Table("pose refinement", ["median rotation (deg)", "median translation (mm)", "views dropped"],
                            [[ref.get("median_rot_deg"), ref.get("median_trans_mm"),
                              len(ref.get("dropped_im_ids", []))]]))
    tables.append(Table("bake", ["atlas", "views", "seconds"],
                        [[f"{report['atlas_resolution']}^2", report["n_views"], report["total_seconds"]]]))
    if "mask_source" in report:  # where the training masks came from (learn_bake.MaskSource)
        tables.append(Table("training masks", ["source", "other known objects", "views with a part hidden by them",
                                               "mean share of the silhouette hidden"],
                            [[report["mask_source"], report.get("mask_other_objects", 0),
                              report.get("mask_views_occluded", 0), report.get("mask_hidden_fraction", 0.0)]],
                            " ".join(x for x in (report["masks"], report.get("masks_note")) if x)))
    warn = report.get("masks_warning")
    glb = f"obj_{oid:06d}.glb"
    page = Page(title=f"texpose bake: object {oid}", tables=tables, figures=_figures(out),
                glb=glb if (out / glb).is_file() else None, poster=_poster(out), configs=_configs(out),
                extra_json={"report.json": report},
                summary=f"{report['n_views']} photos of object {oid} (initial poses: {report['initial_poses']})."
                        + (f" Warning: {warn}." if warn else f" Masks: {report.get('masks')}."))
    return write_report(out, page)


def _poster(out: Path) -> str | None:
    for rel in ("side_by_side.png", "preview_real_cad_field_baked.png", "baked/preview_real_cad_field_baked.png"):
        if (out / rel).is_file():
            return rel
    return None


def demo_page(out: Path, report: dict) -> Path:
    """runs/bake_demo/report.html: the demo's scores, figures and the textured model."""
    p = report["psnr_db"]
    rows = [["true texture", p["cad_vs_true_texture"], p["baked_vs_true_texture"]],
            ["true texture, white-balanced", p["cad_vs_true_texture_wb"], p["baked_vs_true_texture_wb"]],
            ["photos", p["cad_vs_photo"], p["baked_vs_photo"]]]
    tables = [Table("held-out views, PSNR inside the object (dB)", ["against", "CAD colours", "learned"],
                    rows, report["what"])]
    pe = report.get("pose_errors")
    if pe:
        prow = [[label, len(pe[k]["per_view"]), pe[k]["median_rot_deg"], pe[k]["median_trans_mm"]]
                for label, k in (("initial (noisy)", "initial"), ("initial, views kept", "initial_kept"),
                                 ("refined, views kept", "refined_kept")) if pe.get(k)]
        note = (f"views dropped by the refinement: {pe['dropped_im_ids'] or 'none'}; kept at their initial pose "
                f"(their refined silhouette fitted the mask worse): {pe.get('kept_initial_im_ids') or 'none'}; "
                f"masks: {report.get('masks', 'CAD silhouettes at the noisy poses')}"
                if report.get("pose_refinement") else "pose refinement off")
        tables.append(Table("training poses against the truth", ["poses", "views", "median rotation error (deg)",
                                                                  "median translation error (mm)"], prow, note))
    secs = report["seconds"]
    tables.append(Table("time (s)", list(secs), [[secs[k] for k in secs]]))
    page = Page(title="texpose demo: a texture learned from photos with noisy poses",
                summary=f"{report['n_train']} training photos, {report['n_test']} held-out; pose noise "
                        f"{report['pose_noise']}; {report['seconds']['total']:.0f} s.",
                tables=tables,
                figures=_figures(out), glb="baked/obj_000001.glb" if (out / "baked/obj_000001.glb").is_file() else None,
                poster=_poster(out), configs=_configs(out), extra_json={"report.json": report})
    return write_report(out, page)


def selfsup_page(out: Path, metrics: dict, models: dict[str, str]) -> Path:
    """OUT/report.html of the loop: before / after / gain per object, the curves and overlays, and the
    last loop's textured models (copied into OUT/report_models/ so that the folder stands alone)."""
    rows = []
    for k, after in metrics["selfsup"]["per_object"].items():
        before = metrics["syn"]["per_object"].get(k, {})
        for m, name in METRIC_NAMES.items():
            if after.get(m) is not None and before.get(m) is not None:
                rows.append([f"obj {k}", name, 100 * before[m], 100 * after[m], 100 * (after[m] - before[m])])
    glbs = {}
    for k, ply in sorted(models.items()):
        src = Path(ply).with_suffix(".glb")
        if src.is_file():
            (out / "report_models").mkdir(parents=True, exist_ok=True)
            glbs[k] = f"report_models/{src.name}"
            shutil.copyfile(src, out / glbs[k])
    page = Page(title=f"texpose selfsup ({metrics['scheme']}, {metrics['loops']} loop(s))",
                summary=f"{metrics['train_images']} unlabelled training images, {metrics['test_images']} test "
                        f"images; boxes: {metrics.get('boxes')}.",
                tables=[Table("test images, % (synthetic-only -> self-supervised)",
                              ["object", "metric", "before", "after", "gain"], rows)],
                figures=_figures(out), glb=next(iter(glbs.values()), None), configs=_configs(out),
                extra_json={"metrics.json": metrics})
    return write_report(out, page)


def selfsup_demo_page(out: Path, report: dict) -> Path:
    """OUT/report.html of ``texpose selfsup`` without a dataset: (a)-(d) per object, the texture against
    the truth, the figures and the texture learned from the predicted poses in 3D."""
    metrics, methods = report["metrics"], report["methods"]
    objs = sorted(next(iter(metrics.values()))["per_object"], key=int)
    cols = [("add_s_recall", "ADD(-S) %"), ("proj2d_recall", "proj-2D %"), ("cm5deg5_recall", "5cm5deg %"),
            ("median_re_deg", "median rotation error (deg)"), ("median_depth_error", "median depth error (%)")]
    rows = [[methods[k], o] + [metrics[k]["per_object"][o].get(c) for c, _ in cols] for k in methods for o in objs]
    rows += [[methods[k], "mean"] + [metrics[k]["mean"].get(c) for c, _ in cols] for k in methods]
    d = report["demo"]
    gap = report.get("gap_closed")
    tables = [Table("test photos: (a)-(d) per object", ["method", "object", *[n for _, n in cols]], rows,
                    f"boxes: {report['boxes']}; share of the (a) -> (c) gap that (b) closes: "
                    f"{'-' if gap is None else f'{100 * gap:.0f} %'}")]
    tex = report["texture"]
    keys = list(d["texture_psnr_vs_true"])
    trow = [[o] + [tex["per_object"][o][k] for k in keys] + [tex["per_object"][o][f"{k}_wb"] for k in keys]
            for o in tex["per_object"]]
    tables.append(Table("texture against the truth: masked PSNR (dB) of unlit renders at the test poses",
                        ["object", *keys, *[f"{k} (white-balanced)" for k in keys]], trow))
    lab = report.get("label_pose_errors") or {}
    lrow = [[o, k, v["views"], v["median_re_deg"], v["median_te_mm"], 100 * v["re_below_10deg"]]
            for o, r in lab.items() for k, v in r.items()]
    if lrow:
        tables.append(Table("(b)'s labels on the training photos against their truth", [
            "object", "labels", "views", "median rotation error (deg)", "median translation error (mm)",
            "rotation < 10 deg (%)"], lrow, report.get("label_pose_errors_what", "")))
    secs = report["seconds"]
    tables.append(Table("time (s)", list(secs), [[secs[k] for k in secs]]))
    glb = None
    src = Path(report["runs"]["a, b"]) / "loop1" / "texture" / "obj_000001" / "obj_000001.glb"
    if src.is_file():
        (out / "report_models").mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out / "report_models" / src.name)
        glb = f"report_models/{src.name}"
    figures = [(f, c) for f, c in (("texture_vs_truth.png", "test photos: photo | CAD colours | learned from predicted "
                                    "poses | learned from GT poses | true texture (unlit)"),
                                   ("recall_add_s.png", "ADD(-S) recall over the threshold, (a)-(d)"))
               if (out / f).is_file()]
    page = Page(title="texpose selfsup demo: the texture is the only gap",
                summary="ADD(-S) (mean over objects): " + ", ".join(f"{methods[k]} {v:.1f} %" for k, v in
                                                                     d["add_s"].items()) + ".",
                tables=tables, figures=figures, glb=glb, configs=_configs(out), extra_json={"report.json": report})
    return write_report(out, page)
