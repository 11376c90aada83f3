"""The `texpose` command: one subcommand per pipeline stage."""
from __future__ import annotations

import argparse
import sys

from . import __version__
from .data.cli import add_gt_masks_parser
from .eval.cli import add_eval_parser
from .pipeline.cli import add_pipeline_parsers
from .pose.cli import add_pose_parsers
from .pose.detector.cli import add_detector_parsers
from .render.cli import add_render_parser
from .texture.cli import add_learn_texture_parser
from .config import check_out, os_error_message, user_paths  # noqa: F401  (os_error_message: tests import it here)

# in the order of the pipeline; each adds its subcommands (explicit imports: a missing module fails loudly)
PARSERS = (add_gt_masks_parser, add_render_parser, add_learn_texture_parser, add_detector_parsers, add_pose_parsers,
           add_pipeline_parsers, add_eval_parser)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="texpose", description=__doc__)
    ap.add_argument("--version", action="version", version=f"texpose {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for add in PARSERS:
        add(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from .bake.bake import BakeError
    from .data.io import DataError
    from .geometry.mesh import MeshError
    from .render.runner import RenderError
    from .runinfo import DeviceError

    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    try:
        check_out(args.command, getattr(args, "out", None))
        return int(args.func(args) or 0)
    except (DataError, MeshError, BakeError, RenderError, DeviceError) as e:  # named, expected failures
        print(f"texpose {args.command}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:  # a path that cannot be read or written: name it, without a traceback
        if e.filename is None and e.filename2 is None and not isinstance(e, FileNotFoundError):
            raise  # not about a file (the messages of our own FileNotFoundErrors name theirs)
        print(f"texpose {args.command}: error: {os_error_message(e, user_paths(ap, args))}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
