"""``texpose selfsup``, ``texpose run CONFIG`` and ``texpose bake`` (learn + bake + export; the
embedded demo without ``--dataset``)."""
from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

from ..config import ConfigError, default_of, from_dict, merge, parse_overrides
from ..data.io import parse_id_list
from ..bake.export import GLB_FRAMES
from .config import BOXES, SCHEMES, PredictConfig

SET_HELP = ("a config key, dotted for a stage's (e.g. --set render.samples=64 --set pose.minutes=30; values are "
            "JSON); repeatable. The keys: texpose/pipeline/config.py")


def add_pipeline_parsers(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("selfsup", help="the TexPose self-supervision loop: pretrain, predict, learn + bake the "
                                       "texture, render, fine-tune, evaluate (cached stages)",
                       description="Self-supervise a pose estimator on unlabelled real images through the "
                                   "texture learner. Outputs OUT/results_syn.csv, OUT/results_selfsup.csv, "
                                   "OUT/metrics.json, OUT/recall_add_s.png, OUT/overlays/, OUT/timings.json. "
                                   "Every stage is cached in OUT/<stage>/ and skipped when current; a killed run "
                                   "resumes. Sizes: see texpose/pipeline/config.py (CPU defaults fit ~1 h per "
                                   "object on 2 cores).")
    s.add_argument("--dataset", help="BOP dataset root (models/, camera.json, SPLIT/SCENE); without it: the "
                   "embedded demo (texpose.pipeline.selfsup_demo: offline, photos whose only gap to the renders "
                   "is the texture; about 50 min for one object on 2 cores)")
    s.add_argument("--scene-id", type=int, help="(dataset) the scene of the images")
    s.add_argument("--split", default="test")
    s.add_argument("--obj-ids", help="(dataset) objects, e.g. 1,5,9")
    s.add_argument("--train-images", help="(dataset) unlabelled train image ids '3,8,17' or @FILE, a file of them")
    s.add_argument("--test-images", help="(dataset) test image ids or @FILE, a file of them (evaluation only)")
    s.add_argument("--out", help="output folder (needed with --dataset; the demo's default: runs/selfsup_demo)")
    s.add_argument("--objects", type=int, choices=(1, 2), default=None,
                   help="(demo) 1: the blob (default); 2: and a bent capsule")
    s.add_argument("--pose-model", help="a train-pose checkpoint that knows these objects (e.g. one model of the "
                   "dataset: restricted to them): skip pretraining")
    s.add_argument("--pose-objects", help="pretrain one model of these objects (e.g. all of the dataset's) and "
                   "restrict it to --obj-ids, so runs of the others can reuse it (with --models-dir)")
    s.add_argument("--models-dir", help="keep the pretraining (CAD renders + model) here, by its settings, shared "
                   "by every run that pretrains alike (default: in OUT)")
    s.add_argument("--boxes", choices=BOXES, default=None,
                   help="boxes of the real images: detector (default: trained on scene renders of the CAD models, "
                        "or --detector) or gt-jitter (ground-truth boxes with a fixed jitter: a benchmark option, "
                        "named in the outputs)")
    s.add_argument("--detector", metavar="CKPT", help="a train-detector checkpoint of these objects (default: train "
                   "one, kept in --models-dir when given)")
    s.add_argument("--loops", type=int, default=1, help="repeats of stages 2-5 from the last fine-tuned model")
    s.add_argument("--scheme", choices=SCHEMES, default="texpose",
                   help="texpose (default); pseudo: pseudo-pose self-training baseline (render-and-compare "
                        "refined predictions as labels of the real crops); gt: GT poses + masks (upper bound); cad: "
                        "the control, the same fine-tuning on crops of the CAD colours (no labels, no texture)")
    s.add_argument("--device", default="cpu", help="cpu or cuda")
    s.add_argument("--threads", type=int, default=None,
                   help="CPU threads per process (default 1; the demo, one process: every core)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    s.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="ray: one Ray task per object, each object's loop alone in OUT/obj_NNNNNN/ (needs the "
                        "dataset and OUT at the same paths on every node)")
    s.add_argument("--ray-address", default=None, help="a running Ray cluster (default: a local instance)")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=run_selfsup_cli)

    r = sub.add_parser("run", help="run the self-supervision loop from a config file (JSON or YAML)",
                       description="`texpose run CONFIG`: the keys of texpose.pipeline.config.SelfSupConfig "
                                   "(the same options as `texpose selfsup`, stage keys nested or dotted); "
                                   "unknown keys are rejected. Relative paths are relative to the config file.")
    r.add_argument("config", help="CONFIG.json / CONFIG.yaml")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=run_config_cli)
    add_bake_parser(sub)


def _report(summary: dict) -> None:
    m = summary["metrics"]
    print(f"scheme {m['scheme']}, loops {m['loops']}, boxes: {m.get('boxes')}: stages run {summary['ran'] or 'none'}; "
          f"skipped (current) {summary['skipped'] or 'none'}")
    print("synthetic-only:\n" + (summary.get("table_syn") or ""))
    print("self-supervised:\n" + (summary.get("table_selfsup") or ""))
    g = m["gain"]["mean"]
    print("gain (mean): " + ", ".join(f"{k} {v:+.4f}" for k, v in g.items() if v is not None))


#: flags of the dataset mode, which the demo does not take
DATASET_FLAGS = ("scene_id", "obj_ids", "train_images", "test_images", "pose_model", "pose_objects", "models_dir",
                 "detector")


def run_selfsup_cli(args) -> int:
    from .config import config_from_dict
    from .loop import run_selfsup

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.dataset is None:
        return run_selfsup_demo_cli(args)
    missing = [n for n in ("scene_id", "obj_ids", "train_images", "test_images", "out") if getattr(args, n) is None]
    if missing:
        raise ConfigError(f"--dataset needs {', '.join('--' + m.replace('_', '-') for m in missing)}")
    if args.objects is not None:
        raise ConfigError("--objects is the demo's (texpose selfsup without --dataset); with a dataset use --obj-ids")
    d = {"dataset": args.dataset, "scene_id": args.scene_id, "split": args.split,
         "obj_ids": parse_id_list(args.obj_ids, "--obj-ids"),  # bare values are ids; @FILE: a file of them
         "train_images": parse_id_list(args.train_images, "--train-images"),
         "test_images": parse_id_list(args.test_images, "--test-images"), "out": args.out,
         "pose_model": args.pose_model, "pose_objects": parse_id_list(args.pose_objects, "--pose-objects"),
         "models_dir": args.models_dir,
         "detector": args.detector,
         "predict": {"boxes": args.boxes or default_of(PredictConfig, "boxes")},
         "loops": args.loops, "scheme": args.scheme, "device": args.device,
         "threads": args.threads or 1, "seed": args.seed, "progress": not args.quiet}
    extra = parse_overrides(args.set)
    clash = sorted(k for k in set(extra) & set(d) if not (isinstance(d[k], dict) and isinstance(extra[k], dict)))
    if isinstance(extra.get("predict"), dict):
        clash += [f"predict.{k}" for k in sorted(set(extra["predict"]) & set(d["predict"]))]
    if clash:
        raise ConfigError(f"--set {clash}: use the dedicated flags for these")
    cfg = config_from_dict(merge(d, extra), where="texpose selfsup")
    if args.executor == "ray":
        from .scale import run_per_object_ray

        for oid, summary in run_per_object_ray(cfg, args.ray_address).items():
            print(f"object {oid} ({cfg.out}/obj_{oid:06d}):")
            _report(summary)
        return 0
    _report(run_selfsup(cfg))
    return 0


def run_selfsup_demo_cli(args) -> int:
    """``texpose selfsup`` without --dataset: the embedded demo (``--set`` keys of SelfSupDemoConfig)."""
    from .selfsup_demo import SelfSupDemoConfig, run_selfsup_demo

    given = [n for n in DATASET_FLAGS if getattr(args, n) is not None]
    if given:
        raise ConfigError(f"{', '.join('--' + n.replace('_', '-') for n in given)}: options of a dataset run; the "
                          f"demo (no --dataset) makes its own photos")
    if (args.executor, args.scheme, args.loops) != ("local", "texpose", 1) or args.boxes not in (None, "gt-jitter"):
        raise ConfigError("the demo runs (a)-(d) itself, one loop, on jittered GT boxes, locally: --scheme, --loops, "
                          "--boxes detector and --executor are options of a dataset run")
    d = {"seed": args.seed, "device": args.device, "threads": args.threads, "progress": not args.quiet,
         **({"out": args.out} if args.out else {}), **({"objects": args.objects} if args.objects else {})}
    extra = parse_overrides(args.set)
    clash = sorted(set(extra) & set(d))
    if clash:
        raise ConfigError(f"--set {clash}: use the dedicated flags for these")
    cfg = from_dict(SelfSupDemoConfig, merge(d, extra), "texpose selfsup (demo)", Path.cwd(), path_keys=("out",))
    rep = run_selfsup_demo(cfg)
    m, t = rep["demo"]["add_s"], rep["demo"]["texture_psnr_vs_true"]
    print("\ntest photos, ADD(-S) % (mean over objects):\n" + "\n".join(
        f"  {rep['methods'][k]}: {v:.1f}" for k, v in m.items()))
    gap = rep["gap_closed"]
    print(f"share of the (a) -> (c) gap closed by (b): {'-' if gap is None else f'{100 * gap:.0f} %'}")
    print(f"texture against the truth (dB): CAD {t['cad']:.2f}, learned from predicted poses "
          f"{t['learned_predicted_poses']:.2f}, from GT poses {t['learned_gt_poses']:.2f}")
    print(f"wrote {cfg.out}/report.html, report.json ({rep['seconds']['total']:.0f} s)")
    return 0


def run_config_cli(args) -> int:
    from .config import load_config
    from .loop import run_selfsup

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = load_config(args.config, parse_overrides(args.set))
    if args.quiet:
        cfg.progress = False
    _report(run_selfsup(cfg))
    return 0


# ---------------------------------------------------------------- texpose bake
BAKE_DESCRIPTION = """Learn an object's real texture from photos with rough poses, and bake it into a textured mesh.

With no --dataset: the embedded demo (offline, about 7 minutes on 2 CPU cores). It makes an
object with a known true texture, renders "real" photos of it with Blender, perturbs their poses,
learns the texture from them, bakes and exports it, and scores it on held-out photos:
OUT/{side_by_side.png, report.json, baked/obj_000001.{obj,mtl,png,glb,ply}} (OUT: runs/bake_demo).

With a dataset:
    texpose bake --dataset DIR --scene-id N --obj-id K \\
        [--poses FILE] [--masks DIR] [--images 3,8,17] [--out DIR] [--resolution 1024] [--device cpu|cuda]
writes OUT/obj_0000KK.{obj,mtl,png,glb,ply}, obj_0000KK_vc.ply, models_info.json, report.json and
preview PNGs (real crop | CAD colours | field render | baked mesh). OUT: runs/bake_0000KK.
"""


def add_bake_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of ``texpose bake`` / ``scripts/bake_texture.py``; unset ones keep the mode's
    config (the demo's sizes, or LearnBakeConfig's)."""
    from ..texture.cli import add_bf16_argument, add_texture_arguments
    from .demo import DemoConfig
    from .learn_bake import LearnBakeConfig

    d = ap.add_argument_group("dataset mode (all optional; without --dataset the demo runs)")
    d.add_argument("--dataset", help="BOP dataset root (models/obj_NNNNNN.ply, SPLIT/SCENE/rgb, scene_camera.json)")
    d.add_argument("--scene-id", type=int, help="scene (BOP chunk) id")
    d.add_argument("--obj-id", type=int, help="object id (BOP obj_id)")
    d.add_argument("--split", default="test", help="split folder")
    d.add_argument("--poses", help="initial poses: BOP scene_gt-style JSON or a BOP results CSV (the highest "
                                   "score per image is used). Default: the scene's scene_gt.json (ground truth)")
    d.add_argument("--masks", help="folder of visible masks ({im:06d}_{k:06d}.png as mask_visib/, or "
                                   "{im:06d}.png). Default: the visible masks z-buffered from every object of the pose "
                                   "source (scene_gt.json, or a --poses JSON/CSV holding the other objects too); else "
                                   "the CAD silhouette at each initial pose")
    d.add_argument("--images", help="image ids to learn from: '3,8,17' or @FILE, a file of ids. Default: all with "
                                    "a pose")
    d.add_argument("--field", help="a trained texture checkpoint (texture.pt) to bake instead of training")
    d.add_argument("--resolution", type=int, help="atlas side in texels, 16 .. 16384. Default: from the training "
                                                 "images' pixel footprint (demo: 512)")
    d.add_argument("--glb-frame", choices=GLB_FRAMES, default="gltf",
                   help="the GLB's frame: gltf (metres, +Y up, as glTF viewers and Blender expect) or bop (mm, "
                        "the BOP model frame)")
    d.add_argument("--view-dirs", choices=("normal", "views"), default=default_of(LearnBakeConfig, "view_dirs"),
                   help="view direction of the field queries: along the normal, or averaged over the "
                        "training views that saw the point")
    d.add_argument("--radiance", choices=("render", "point"), default=default_of(LearnBakeConfig, "radiance"),
                   help="texel colour: the static branch volume-rendered along the view ray through the "
                        "texel's surface point (what the field's renders show), or the head at the point")
    g = ap.add_argument_group("training")
    add_texture_arguments(g, preset=("demo", DemoConfig().learn.texture))
    g.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="torch device")
    add_bf16_argument(g)
    g.add_argument("--render-device", default="cpu", choices=("cpu", "cuda", "optix"),
                   help="Cycles device for the demo's photos")
    g.add_argument("--threads", type=int, help="CPU threads (default: all cores)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--no-resume", action="store_true", help="retrain even if checkpoints exist in OUT")
    ap.add_argument("--out", help="output folder (default runs/bake_demo, or runs/bake_<obj>)")


def add_bake_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bake", help="learn + bake + export a textured mesh from photos with rough poses "
                                    "(the embedded demo without --dataset)",
                       description=BAKE_DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bake_arguments(p)
    p.set_defaults(func=run_bake)


def learn_bake_config(a: argparse.Namespace, base):
    """``base`` (a LearnBakeConfig) with the command line's training and bake options."""
    from ..texture.cli import apply_texture_arguments

    bake = replace(base.bake, resolution=a.resolution) if a.resolution is not None else base.bake
    bake = replace(bake, glb_frame=getattr(a, "glb_frame", bake.glb_frame))
    return replace(base, texture=apply_texture_arguments(a, base.texture), bake=bake, view_dirs=a.view_dirs, radiance=a.radiance, device=a.device,
                   seed=a.seed, resume=not a.no_resume)


def run_bake(a: argparse.Namespace) -> int:
    from ..bake.bake import resolution_problem

    if a.resolution is not None and resolution_problem(a.resolution):  # before any photo, training or array
        raise ConfigError(f"--resolution {a.resolution}: {resolution_problem(a.resolution)} (the atlas side; leave "
                          f"--resolution out to take it from the training images' pixel footprint)")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return _bake_demo(a) if a.dataset is None else _bake_dataset(a)


def _bake_demo(a: argparse.Namespace) -> int:
    """``texpose bake`` without --dataset: the demo's config through :func:`texpose.pipeline.api.bake_texture`."""
    from . import api
    from .demo import DemoConfig

    base = DemoConfig()
    cfg = replace(base, out=a.out or base.out, seed=a.seed, render_device=a.render_device,
                  learn=learn_bake_config(a, base.learn))
    rep = api.bake_texture(cfg, threads=a.threads).metrics
    p = rep["psnr_db"]
    print(f"\nheld-out views, PSNR inside the object (dB):\n"
          f"  against the true texture: CAD {p['cad_vs_true_texture']:.2f} -> learned "
          f"{p['baked_vs_true_texture']:.2f}\n"
          f"  against the photos:       CAD {p['cad_vs_photo']:.2f} -> learned {p['baked_vs_photo']:.2f}")
    pe = rep["pose_errors"]
    if pe.get("refined_kept"):
        i, r = pe["initial_kept"], pe["refined_kept"]
        print(f"training poses against the truth (median, {len(r['per_view'])} views kept): noisy "
              f"{i['median_rot_deg']:.2f} deg / {i['median_trans_mm']:.2f} mm -> refined {r['median_rot_deg']:.2f} "
              f"deg / {r['median_trans_mm']:.2f} mm; dropped {pe['dropped_im_ids'] or 'none'}; kept at the "
              f"initial pose {pe.get('kept_initial_im_ids') or 'none'}")
    print(f"wrote {cfg.out}/side_by_side.png, report.json, report.html and baked/ ({rep['seconds']['total']:.0f} s)")
    return 0


def _bake_dataset(a: argparse.Namespace) -> int:
    """``texpose bake --dataset``: its inputs and config through :func:`texpose.pipeline.api.bake_texture`."""
    from . import api
    from .learn_bake import BakeInputs, LearnBakeConfig

    missing = [n for n in ("scene_id", "obj_id") if getattr(a, n) is None]
    if missing:
        raise ConfigError(f"--dataset needs {', '.join('--' + m.replace('_', '-') for m in missing)}")
    inp = BakeInputs(dataset=a.dataset, scene_id=a.scene_id, obj_id=a.obj_id, split=a.split,
                     out=a.out or f"runs/bake_{a.obj_id:06d}", poses=a.poses, masks=a.masks,
                     images=parse_id_list(a.images, "--images"), field=a.field, masks_from_poses=a.masks_from_poses)
    rep = api.bake_texture(inp, learn_bake_config(a, LearnBakeConfig()), threads=a.threads).metrics
    p = rep["psnr_train_views_db"]
    print(f"\nPSNR inside the masks of the training crops: CAD {p['cad']:.2f} dB, learned (baked) "
          f"{p['baked']:.2f} dB\nwrote {inp.out}: {', '.join(Path(f[0]).name for f in rep['files'].values())}")
    r = rep["pose_refinement"]
    if r["enabled"]:
        print(f"poses refined: median {r['median_rot_deg']:.2f} deg / {r['median_trans_mm']:.2f} mm, "
              f"{len(r['dropped_im_ids'])} view(s) dropped {r['dropped_im_ids']}; {r['poses']}")
    return 0
