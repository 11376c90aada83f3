"""Stage chaining: the TexPose self-supervision loop (`texpose selfsup`, `texpose run CONFIG`).

See :mod:`texpose.pipeline.loop` for the stages and the output layout,
:mod:`texpose.pipeline.config` for every option and its CPU / GPU sizes.
"""
from __future__ import annotations

import argparse
import json
import logging

from .config import SCHEMES, ConfigError, SelfSupConfig, config_from_dict, load_config

__all__ = ["SelfSupConfig", "ConfigError", "config_from_dict", "load_config", "run_selfsup",
           "add_pipeline_parsers"]


def run_selfsup(cfg: SelfSupConfig) -> dict:
    from .loop import run_selfsup as _run

    return _run(cfg)


def add_pipeline_parsers(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("selfsup", help="the TexPose self-supervision loop: pretrain, predict, learn + bake the "
                                       "texture, render, fine-tune, evaluate (cached stages)",
                       description="Self-supervise a pose estimator on unlabelled real images through the "
                                   "texture learner. Outputs OUT/results_syn.csv, OUT/results_selfsup.csv, "
                                   "OUT/metrics.json, OUT/recall_add_s.png, OUT/overlays/, OUT/timings.json. "
                                   "Every stage is cached in OUT/<stage>/ and skipped when current; a killed run "
                                   "resumes. Sizes: see texpose/pipeline/config.py (CPU defaults fit ~1 h per "
                                   "object on 2 cores).")
    s.add_argument("--dataset", required=True, help="BOP dataset root (models/, camera.json, SPLIT/SCENE)")
    s.add_argument("--scene-id", type=int, required=True)
    s.add_argument("--split", default="test")
    s.add_argument("--obj-ids", required=True, help="objects, e.g. 1,5,9")
    s.add_argument("--train-images", required=True, help="unlabelled train image ids '3,8,17' or a file of them")
    s.add_argument("--test-images", required=True, help="test image ids or a file of them (evaluation only)")
    s.add_argument("--out", required=True)
    s.add_argument("--pose-model", help="a train-pose checkpoint of these objects: skip pretraining")
    s.add_argument("--loops", type=int, default=1, help="repeats of stages 2-5 from the last fine-tuned model")
    s.add_argument("--scheme", choices=SCHEMES, default="texpose",
                   help="texpose (default); pseudo: pseudo-pose self-training baseline (render-and-compare "
                        "refined predictions as labels of the real crops); gt: GT poses + masks (upper bound)")
    s.add_argument("--device", default="cpu", help="cpu or cuda")
    s.add_argument("--threads", type=int, default=1, help="CPU threads per process (default 1)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                   help="any other config key, e.g. --set renders=50 --set pretrain_minutes=2 (repeatable)")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=run_selfsup_cli)

    r = sub.add_parser("run", help="run the self-supervision loop from a config file (JSON or YAML)",
                       description="`texpose run CONFIG`: the keys of texpose.pipeline.config.SelfSupConfig "
                                   "(the same options as `texpose selfsup`); unknown keys are rejected. "
                                   "Relative paths are relative to the config file.")
    r.add_argument("config", help="CONFIG.json / CONFIG.yaml")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=run_config_cli)


def _parse_set(items: list[str]) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(f"--set {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def _report(summary: dict) -> None:
    m = summary["metrics"]
    print(f"scheme {m['scheme']}, loops {m['loops']}: stages run {summary['ran'] or 'none'}; "
          f"skipped (current) {summary['skipped'] or 'none'}")
    print("synthetic-only:\n" + (summary.get("table_syn") or ""))
    print("self-supervised:\n" + (summary.get("table_selfsup") or ""))
    g = m["gain"]["mean"]
    print("gain (mean): " + ", ".join(f"{k} {v:+.4f}" for k, v in g.items() if v is not None))


def run_selfsup_cli(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    d = {"dataset": args.dataset, "scene_id": args.scene_id, "split": args.split, "obj_ids": args.obj_ids,
         "train_images": args.train_images, "test_images": args.test_images, "out": args.out,
         "pose_model": args.pose_model, "loops": args.loops, "scheme": args.scheme, "device": args.device,
         "threads": args.threads, "seed": args.seed, "progress": not args.quiet}
    extra = _parse_set(args.set)
    clash = sorted(set(extra) & set(d))
    if clash:
        raise ConfigError(f"--set {clash}: use the dedicated flags for these")
    cfg = config_from_dict({**d, **extra}, where="texpose selfsup")
    _report(run_selfsup(cfg))
    return 0


def run_config_cli(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = load_config(args.config)
    if args.quiet:
        cfg.progress = False
    _report(run_selfsup(cfg))
    return 0
