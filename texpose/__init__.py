"""texpose: self-supervised 6D pose learning through neural texture learning (TexPose, CVPR 2023).

The Python API (:mod:`texpose.api`), loaded on first use so that ``import texpose`` imports neither torch nor
Blender: ``texpose.render_job``, ``texpose.learn_texture``, ``texpose.bake_texture``,
``texpose.evaluate_results`` and their typed configs (``texpose.JobSpec``, ``texpose.BakeInputs``, ...).
"""
from __future__ import annotations


def _version() -> str:
    """The installed distribution's version, else (a source tree that was not installed) pyproject.toml's."""
    from importlib import metadata

    try:
        return metadata.version("texpose")
    except metadata.PackageNotFoundError:
        return _pyproject_version()


def _pyproject_version() -> str:
    import tomllib
    from pathlib import Path

    try:
        with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "0+unknown"


__version__ = _version()

#: the names of texpose.api, re-exported here on first use (tests/test_api.py checks the two lists agree)
_API_NAMES = frozenset({
    "render_job", "learn_texture", "bake_texture", "evaluate_results",
    "JobSpec", "ObjectSpec", "MaterialSpec", "CameraSpec", "PoseSource", "RandomViews", "CropSpec", "RecipeSpec",
    "RenderSettings", "load_job",
    "LearnTextureInputs", "LearnTextureResult", "LearnConfig", "PretrainConfig", "TextureConfig", "FieldConfig",
    "RefineConfig",
    "BakeInputs", "LearnBakeConfig", "BakeConfig", "DemoConfig", "BakeOutputs",
    "EvalConfig", "EvalReport", "EvalResult", "PoseEstimate", "read_results", "write_results",
    "DataError", "JobError", "RenderError",
})
__all__ = ["__version__", *sorted(_API_NAMES)]


def __getattr__(name: str):
    if name in _API_NAMES:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'texpose' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | _API_NAMES)
