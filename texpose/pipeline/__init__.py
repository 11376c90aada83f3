"""Stage chaining: the TexPose self-supervision loop (`texpose selfsup`, `texpose run CONFIG`),
learn-and-bake (`texpose bake`) and the embedded demo.

- :mod:`~texpose.pipeline.config`: the config tree (one sub-config per stage) and its CPU / GPU sizes;
- :mod:`~texpose.pipeline.loop`: :func:`run_selfsup`, the list of stages;
- :mod:`~texpose.pipeline.stages`: the stages; :mod:`~texpose.pipeline.cache`: their caching;
- :mod:`~texpose.pipeline.report`: metrics, curves and overlays; :mod:`~texpose.pipeline.cli`: the parsers;
- :mod:`~texpose.pipeline.learn_bake`: learn a texture and bake it; :mod:`~texpose.pipeline.demo`: the demo.
"""
from __future__ import annotations

from ..config import ConfigError
from .config import SelfSupConfig, config_from_dict, load_config

__all__ = ["SelfSupConfig", "ConfigError", "config_from_dict", "load_config", "run_selfsup"]


def run_selfsup(cfg: SelfSupConfig) -> dict:
    from .loop import run_selfsup as _run

    return _run(cfg)
