"""The `texpose` command: one subcommand per pipeline stage."""
from __future__ import annotations

import argparse
import importlib
import sys

# (module, function adding the subparser); a stage whose module is absent is not offered.
_STAGES = [
    ("texpose.data.cli", "add_gt_masks_parser"),
    ("texpose.eval.cli", "add_eval_parser"),
    ("texpose.render.cli", "add_render_parser"),
    ("texpose.texture.cli", "add_learn_texture_parser"),
    ("texpose.bake.cli", "add_bake_parser"),
    ("texpose.pose.cli", "add_pose_parsers"),
    ("texpose.pipeline", "add_pipeline_parsers"),
]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="texpose", description=__doc__)
    ap.add_argument("--version", action="version", version=f"texpose {importlib.import_module('texpose').__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for mod, fn in _STAGES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name == mod:
                continue
            raise
        getattr(m, fn)(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from .data.io import DataError
    from .geometry.mesh import MeshError

    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (DataError, MeshError, FileNotFoundError) as e:
        print(f"texpose {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
