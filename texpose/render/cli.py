"""``texpose render``: render a job file, or re-render given poses with models.

    texpose render JOB.json|yaml [--shards N --workers N --device cuda]
    texpose render --models DIR --poses scene_gt.json --cameras scene_camera.json \
                   --out DIR [--images 3,8] [--recipe black] [--width 640 --height 480]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from ..data.bop import read_camera, read_scene_gt
from ..data.io import DataError, parse_id_list
from .runner import EXECUTORS
from .spec import (DENOISERS, QUALITY_PRESETS, CameraSpec, JobError, JobSpec, ObjectSpec, PoseSource, RecipeSpec,
                   RenderSettings, load_job, quality_settings)


def add_render_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("render", help="render a BOP dataset with Blender (Cycles)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("job", nargs="?", help="job file (JSON or YAML)")
    p.add_argument("--models", help="folder of BOP models obj_NNNNNN.ply (re-render mode)")
    p.add_argument("--poses", help="scene_gt.json of the poses to render (re-render mode)")
    p.add_argument("--cameras", help="scene_camera.json with each image's cam_K (re-render mode)")
    p.add_argument("--out", help="output folder (overrides the job's out_dir)")
    p.add_argument("--recipe", default=None, help="scene recipe: black, plain, hdri, images, room, physics (the "
                                                  "last with a job of pose.kind physics)")
    p.add_argument("--images", default=None, help="re-render mode: image ids '3,8,17' or @FILE, a file of them "
                                                   "(default: every image of --poses)")
    p.add_argument("--backgrounds", default=None, help="folder of background photos (recipe images)")
    p.add_argument("--camera-json", default=None, help="BOP camera.json for width/height (re-render mode)")
    p.add_argument("--width", type=int, default=None)
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--quality", choices=tuple(QUALITY_PRESETS), default=None,
                   help="named Cycles settings: fast (8 spp, no denoiser; the default), clean (8 spp + Open Image "
                        "Denoise), high (32 spp + OIDN balanced); --samples/--denoise override them")
    p.add_argument("--samples", type=int, default=None)
    p.add_argument("--denoise", choices=DENOISERS, default=None,
                   help="none, oidn (one denoiser per worker, beauty pass only) or cycles (Cycles' own, per frame)")
    p.add_argument("--shards", type=int, default=None)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="Blender threads per worker")
    p.add_argument("--device", choices=("cpu", "cuda", "optix"), default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--split", default=None, help="split folder name (default train_pbr; re-render: test)")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local: shards as processes here; ray: shards as Ray tasks (a local instance, or "
                        "--ray-address), the same output")
    p.add_argument("--ray-address", default=None, help="a running Ray cluster (ray start --head) to render on")
    p.add_argument("--shared-fs", action="store_true",
                   help="ray: the workers see OUT and the inputs at the same paths and write in place "
                        "(default: inputs and frames travel through Ray)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--contact-sheet", action="store_true", help="also write OUT/contact_sheet.png")
    p.set_defaults(func=run_render)
    return p


def job_from_args(a: argparse.Namespace) -> JobSpec:
    """The job described by the command line (a job file plus overrides, or re-render flags)."""
    if a.job:
        if a.images:
            raise DataError("texpose render: --images picks images of --poses (re-render mode); a job lists "
                            "its own (pose.im_ids); background photos: --backgrounds")
        job = load_job(a.job, validate=False)
        if a.out:
            job.out_dir = str(Path(a.out).resolve())
    else:
        missing = [f for f in ("models", "poses", "cameras", "out") if getattr(a, f) is None]
        if missing:
            raise DataError("texpose render: give a JOB file, or all of --models --poses --cameras --out "
                            f"(missing: {', '.join('--' + m for m in missing)})")
        models = Path(a.models)
        gt = read_scene_gt(a.poses)
        ids = sorted({g.obj_id for v in gt.values() for g in v})
        if not models.is_dir():
            raise DataError(f"--models {models}: folder not found")
        missing = [oid for oid in ids if not (models / f"obj_{oid:06d}.ply").is_file()]
        if missing:  # not left out of the renders and their scene_gt without a word
            more = f"; objects {missing[1:]} have none either" if len(missing) > 1 else ""
            raise DataError(f"{models / f'obj_{missing[0]:06d}.ply'}: model not found (object {missing[0]} of "
                            f"--poses {a.poses}{more})")
        objs = [ObjectSpec(path=str((models / f"obj_{oid:06d}.ply").resolve()), obj_id=oid) for oid in ids]
        if not objs:
            raise DataError(f"--poses {a.poses}: no object instance in it to render")
        W, H = 640, 480
        cam_json = a.camera_json
        if cam_json is None:  # BOP layout: DATASET/camera.json next to DATASET/SPLIT/SCENE/scene_camera.json
            cands = [Path(a.cameras).resolve().parent / "camera.json"]
            cands += [q / "camera.json" for q in Path(a.cameras).resolve().parents[1:3]]
            cam_json = next((str(c) for c in cands if c.is_file()), None)
        if cam_json:
            ci = read_camera(cam_json)
            W, H = ci.width, ci.height
        job = JobSpec(objects=objs, out_dir=str(Path(a.out).resolve()),
                      pose=PoseSource(kind="list", scene_gt=str(Path(a.poses).resolve()),
                                      scene_camera=str(Path(a.cameras).resolve()),
                                      im_ids=parse_id_list(a.images, "--images")),
                      camera=CameraSpec(width=a.width or W, height=a.height or H),
                      recipe=RecipeSpec(name=a.recipe or "black"), render=RenderSettings(),
                      split=a.split or "test")
    if a.recipe and a.job:
        job.recipe.name = a.recipe
    if a.backgrounds:
        job.recipe.images = str(Path(a.backgrounds).resolve())
    if a.quality:
        for k, v in quality_settings(a.quality, "--quality").items():
            setattr(job.render, k, v)
    for k_arg, obj, attr in (("samples", job.render, "samples"), ("denoise", job.render, "denoise"),
                             ("shards", job, "shards"),
                             ("workers", job, "workers"), ("device", job.render, "device"),
                             ("seed", job, "seed"), ("split", job, "split"), ("width", job.camera, "width"),
                             ("height", job.camera, "height")):
        v = getattr(a, k_arg)
        if v is not None:
            setattr(obj, attr, v)
    try:
        return job.validate()
    except JobError as e:  # one line naming the job file (or the flags) the values came from
        problems = getattr(e, "problems", None) or [str(e)]
        raise JobError(f"{a.job or 'texpose render'}: invalid render job: {'; '.join(problems)}") from None


def run_render(args: argparse.Namespace) -> int:
    """``texpose render``: the job of the command line (:func:`job_from_args`) through :func:`~texpose.render.api.
    render_job`, the function the Python API calls ``texpose.render_job``."""
    import sys

    from . import api
    from .runner import RenderError

    job = job_from_args(args)
    try:
        out = api.render_job(job, threads=args.threads, progress=not args.no_progress, executor=args.executor,
                             ray_address=args.ray_address, shared_fs=args.shared_fs,
                             contact_sheet=args.contact_sheet)
    except RenderError as e:
        print(f"texpose render: error: {e}", file=sys.stderr)
        return 1
    print(f"rendered into {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry point (``python -m texpose.render.cli render ...``)."""
    ap = argparse.ArgumentParser(prog="texpose")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_render_parser(sub)
    a = ap.parse_args(argv)
    import sys

    from ..config import check_out, disk_full_message, interrupted_message, is_disk_full, os_error_message, user_paths
    from ..runinfo import DeviceError, check_render_device

    a.command = "render"
    try:
        check_out("render", a.out)
        if a.device is not None:
            check_render_device(a.device)
        return a.func(a)
    except (DataError, DeviceError) as e:
        print(f"texpose render: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ntexpose render: {interrupted_message(a.out)}", file=sys.stderr)
        return 130
    except OSError as e:  # as the texpose command: the path the user gave, in one line
        if is_disk_full(e):
            print(f"texpose render: error: {disk_full_message(e, user_paths(ap, a), a.out)}", file=sys.stderr)
            return 1
        if e.filename is None and e.filename2 is None:
            raise
        print(f"texpose render: error: {os_error_message(e, user_paths(ap, a))}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
