"""Physics scenes (pose.kind "physics", recipe "physics"): are they physical, and what do they cost?

    python benchmarks/physics_scenes.py [--scenes 100] [--frames 12] [--samples 8] [--threads 1] [--out DIR]

1. ``--scenes`` scenes of the 8 LM-O models (all of them in each scene) and 2-6 distractor primitives, dropped and
   settled by Blender's rigid-body world in this process (texpose.render.blender.physics), each checked on the
   meshes (texpose.render.physics.check_settled): the largest interpenetration, bodies neither on the floor nor on
   another body, bodies that left the room, the drops needed, the frames and seconds simulated and checked.
2. ``--frames`` labelled 640x480 frames (LM-O's camera) of physics scenes (3 views a scene) and as many of the
   ``hdri`` and ``room`` recipes with the same objects (8 at random views, floating) and the same samples, in the
   same run: seconds per frame, the simulation's share, and the ratios to hdri. A contact sheet of the physics frames with their visible masks
   is written to OUT/contact_sheet.png.

Prints markdown tables; writes OUT/physics_scenes.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
LMO = REPO / ".." / "shared" / "data" / "lmo"
IDS = (1, 5, 6, 8, 9, 10, 11, 12)


def check_scenes(n: int, seed: int) -> dict:
    import trimesh

    from texpose.render.blender.physics import settle
    from texpose.render.physics import check_settled
    from texpose.render.spec import PhysicsScenes

    spec = PhysicsScenes(targets=(8, 8), primitives=(2, 6))
    meshes = {i: trimesh.load(LMO / "models" / f"obj_{o:06d}.ply", process=False) for i, o in enumerate(IDS)}
    rows, calls = [], []

    def timed(bodies, spec):  # the simulation, timed, and each drop's own check (also the rejected ones)
        t0 = time.perf_counter()
        poses, frames = settle(bodies, spec)
        t1 = time.perf_counter()
        rep = check_settled(bodies, poses, spec, frames)
        calls.append({"sim_s": t1 - t0, "check_s": time.perf_counter() - t1, "bodies": len(bodies), **rep.to_dict()})
        return poses, frames

    from texpose.render.physics import settle_scene
    from texpose.render.spec import JobError

    for s in range(n):
        calls.clear()
        try:
            _, _, rep = settle_scene(meshes, spec, [seed, s], timed)
            final = {**rep.to_dict(), "failed": False}
        except JobError as e:
            final = {"failed": True, "error": str(e)}
        rows.append({"scene": s, "drops": [dict(c) for c in calls], **final})
        last = calls[-1]
        print(f"scene {s}: {len(calls)} drop(s), {last['bodies']} bodies, {last['frames']} frames, "
              f"{sum(c['sim_s'] for c in calls):.1f} + {sum(c['check_s'] for c in calls):.1f} s, penetration "
              f"{last['max_penetration_mm']:.2f} mm, unsupported {last['unsupported']}", flush=True)
    drops = [c for r in rows for c in r["drops"]]
    ok = [r for r in rows if not r["failed"]]
    pen = np.array([r["max_penetration_mm"] for r in ok] or [np.nan])
    return {"scenes": rows, "n": n, "accepted": len(ok), "max_penetration_mm": float(np.nanmax(pen)),
            "over_1mm": int((pen > 1.0).sum()), "with_unsupported": sum(bool(r["unsupported"]) for r in ok),
            "with_removed": sum(bool(r["removed"]) for r in ok), "drops": len(drops),
            "drops_rejected": len(drops) - len(ok),
            "drops_unsupported": sum(bool(c["unsupported"]) for c in drops),
            "drops_at_max_frames": sum(c["frames"] > spec.max_frames for c in drops),
            "median_frames": float(np.median([c["frames"] for c in drops])),
            "sim_s_per_scene": float(np.mean([sum(c["sim_s"] for c in r["drops"]) for r in rows])),
            "check_s_per_scene": float(np.mean([sum(c["check_s"] for c in r["drops"]) for r in rows]))}


def render_frames(kind: str, frames: int, samples: int, threads: int, out: Path, params: dict | None = None,
                  bounces: int | None = None) -> dict:
    from texpose.render.runner import run_job
    from texpose.render.spec import job_from_dict

    cams = json.loads((LMO / "test" / "000002" / "scene_camera.json").read_text())
    K = next(iter(cams.values()))["cam_K"]
    objs = [{"path": str((LMO / "models" / f"obj_{o:06d}.ply").resolve()), "obj_id": o} for o in IDS]
    pose = {"random": {"distance_mm": [550.0, 1250.0], "elevation_deg": [20.0, 80.0]}}
    if kind == "physics":
        pose.update(kind="physics", physics={"views_per_scene": 3, "targets": [8, 8], "primitives": [2, 6]})
        recipe = {"name": "physics", "params": params or {}}
    else:  # today's recipes: the 8 objects at random views around the first, floating
        pose["random"].update(objects_per_frame=8, scatter_mm=250.0)
        recipe = {"name": kind}
    d = {"objects": objs, "out_dir": str(out / kind), "num_frames": frames, "seed": 1, "pose": pose,
         "camera": {"width": 640, "height": 480, "cam_K": K}, "recipe": recipe,
         "render": {"samples": samples, "threads": threads, **({"max_bounces": bounces} if bounces is not None else {})}}
    t0 = time.perf_counter()
    root = run_job(job_from_dict(d).validate(), workers=1, threads=threads, progress=False)
    wall = time.perf_counter() - t0
    timing = json.loads(next((root / "logs").glob("*.timing.json")).read_text())
    per = [f["total_s"] for f in timing["frames"]]
    return {"frames": frames, "wall_s": wall, "setup_s": timing["setup_s"], "per_frame_s": float(np.mean(per)),
            "root": str(root)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-bounces", type=int, default=None, help="render.max_bounces of both recipes (default: "
                                                                      "the render settings')")
    ap.add_argument("--physics-params", default="{}", help="JSON overrides of the physics recipe, e.g. "
                                                         "'{\"closed\": false}' (the floor without walls and ceiling)")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench_physics"))
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    report = {"args": vars(args)}
    if args.scenes:
        c = report["check"] = check_scenes(args.scenes, args.seed)
        print(f"\n**{c['n']} physics scenes of the 8 LM-O models and 2-6 primitives** (Blender rigid bodies, checked "
              f"on the meshes; a drop that fails the check is dropped again, up to 3 times)\n\n"
              f"| scenes accepted | largest interpenetration | over 1 mm | a body unsupported | a body out | "
              f"drops (rejected; of them unsupported; at max_frames) | median frames | simulation + check a scene, s "
              f"|\n|---|---|---|---|---|---|---|---|\n"
              f"| {c['accepted']} / {c['n']} | {c['max_penetration_mm']:.2f} mm | {c['over_1mm']} | "
              f"{c['with_unsupported']} | {c['with_removed']} | {c['drops']} ({c['drops_rejected']}; "
              f"{c['drops_unsupported']}; {c['drops_at_max_frames']}) | {c['median_frames']:.0f} | "
              f"{c['sim_s_per_scene']:.1f} + {c['check_s_per_scene']:.1f} |")
    if args.frames:
        pp = json.loads(args.physics_params)
        r = report["render"] = {k: render_frames(k, args.frames, args.samples, args.threads, out, pp, args.max_bounces)
                                for k in ("hdri", "room", "physics")}
        n_scenes = -(-args.frames // 3)
        ph, hd, rm = r["physics"], r["hdri"], r["room"]
        # the simulation happens while the shard plans its frames, before the first render (setup_s)
        print(f"\n**Seconds per labelled 640x480 frame, {args.samples} samples, {args.threads} thread(s), "
              f"max_bounces {args.max_bounces or 'default'}, physics recipe {pp or 'default'}**\n\n"
              f"| recipe | per frame (render + labels) | set-up incl. simulation | wall per frame | ratio to hdri "
              f"|\n|---|---|---|---|---|\n"
              f"| hdri (8 objects, random views) | {hd['per_frame_s']:.2f} | {hd['setup_s']:.1f} | "
              f"{hd['wall_s'] / hd['frames']:.2f} | 1.00 |\n"
              f"| room (8 objects, random views, floating) | {rm['per_frame_s']:.2f} | {rm['setup_s']:.1f} | "
              f"{rm['wall_s'] / rm['frames']:.2f} | {rm['wall_s'] / hd['wall_s']:.2f} |\n"
              f"| physics ({n_scenes} scenes x 3 views) | {ph['per_frame_s']:.2f} | {ph['setup_s']:.1f} | "
              f"{ph['wall_s'] / ph['frames']:.2f} | {ph['wall_s'] / hd['wall_s']:.2f} |\n\n"
              f"(the simulations and checks: {ph['setup_s'] - rm['setup_s']:.1f} s more set-up than the room's, "
              f"{(ph['setup_s'] - rm['setup_s']) / ph['frames']:.2f} s a frame)")
        from texpose.render.contact_sheet import contact_sheet

        contact_sheet(Path(ph["root"]) / "train_pbr", out / "contact_sheet.png", max_images=12, cols=4)
        print(f"{out / 'contact_sheet.png'}")
    (out / "physics_scenes.json").write_text(json.dumps(report, indent=1))
    print(out / "physics_scenes.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
