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


#: subcommands whose --device is Blender's (Cycles: cpu, cuda, optix); every other --device is torch's
BLENDER_DEVICE = ("render",)


def check_devices(args: argparse.Namespace) -> None:
    """The devices a command is given, checked first thing (not after a minute of rendering photos): torch's
    ``--device`` (:func:`texpose.runinfo.check_device`), Blender's (``render --device``, ``--render-device``)."""
    from .runinfo import check_device, check_render_device

    dev = getattr(args, "device", None)
    if dev is not None and args.command in BLENDER_DEVICE:
        check_render_device(dev)
    elif dev is not None and dev != "cpu":
        check_device(dev)
    if getattr(args, "render_device", None) is not None:
        check_render_device(args.render_device, "--render-device")


def main(argv: list[str] | None = None) -> int:
    from .bake.bake import BakeError
    from .config import disk_full_message, interrupted_message, is_disk_full
    from .data.io import DataError
    from .geometry.mesh import MeshError
    from .render.runner import RenderError
    from .runinfo import DeviceError

    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    out = getattr(args, "out", None)
    try:
        check_out(args.command, out)
        check_devices(args)
        return int(args.func(args) or 0)
    except (DataError, MeshError, BakeError, RenderError, DeviceError) as e:  # named, expected failures
        print(f"texpose {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C: every output is written atomically, so what is there is complete
        print(f"\ntexpose {args.command}: {interrupted_message(out)}", file=sys.stderr)
        return 130
    except OSError as e:  # a path that cannot be read or written: name it, without a traceback
        if is_disk_full(e):  # torch.save, USD, every atomic write: OSError(ENOSPC, the file)
            msg = disk_full_message(e, user_paths(ap, args), out)
            print(f"texpose {args.command}: error: {msg}", file=sys.stderr)
            return 1
        if e.filename is None and e.filename2 is None and not isinstance(e, FileNotFoundError):
            raise  # not about a file (the messages of our own FileNotFoundErrors name theirs)
        print(f"texpose {args.command}: error: {os_error_message(e, user_paths(ap, args))}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
