"""texpose's Python API: the users' jobs as functions, typed configs in, paths or results out.

    render_job(job, out=None, ...) -> Path              a JobSpec or job file -> a BOP dataset (texpose render)
    learn_texture(inputs, config=None, ...) -> LearnTextureResult   photos + poses -> texture.pt (learn-texture)
    bake_texture(inputs=None, config=None, ...) -> BakeOutputs      learn + bake + export (texpose bake; None: demo)
    evaluate_results(dataset, results, config=None, ...) -> EvalResult   a results CSV -> metrics (texpose eval)

Each is the function its command runs: the command builds the same typed config from its flags and calls
it. Relative paths are taken relative to the current folder (those in a job file: to that file). Units: mm
for poses, distances and meshes (BOP), degrees for angles, pixels for intrinsics (OpenCV camera).
``import texpose`` stays cheap: these names are loaded from this module on first use.
"""
from __future__ import annotations

from .bake.bake import BakeConfig
from .data.io import DataError
from .data.results import PoseEstimate, read_results, write_results
from .eval.api import EvalResult, evaluate_results
from .eval.evaluate import EvalConfig, EvalReport
from .pipeline.api import BakeOutputs, bake_texture
from .pipeline.demo import DemoConfig
from .pipeline.learn_bake import BakeInputs, LearnBakeConfig
from .render.api import render_job
from .render.jobfiles import RenderError
from .render.spec import (CameraSpec, CropSpec, JobError, JobSpec, MaterialSpec, ObjectSpec, PoseSource, RandomViews,
                          RecipeSpec, RenderSettings, load_job)
from .texture.api import LearnTextureInputs, LearnTextureResult, learn_texture
from .texture.config import FieldConfig, LearnConfig, PretrainConfig, RefineConfig, TextureConfig

# texpose/__init__.py holds the same names (_API_NAMES, so that `import texpose` needs no import of this module;
# one list imported by both would be an import cycle): tests/test_api.py checks the two agree
__all__ = [
    # the jobs
    "render_job", "learn_texture", "bake_texture", "evaluate_results",
    # render: the job spec (texpose/render/spec.py)
    "JobSpec", "ObjectSpec", "MaterialSpec", "CameraSpec", "PoseSource", "RandomViews", "CropSpec", "RecipeSpec",
    "RenderSettings", "load_job",
    # texture learning
    "LearnTextureInputs", "LearnTextureResult", "LearnConfig", "PretrainConfig", "TextureConfig", "FieldConfig",
    "RefineConfig",
    # learn + bake + export
    "BakeInputs", "LearnBakeConfig", "BakeConfig", "DemoConfig", "BakeOutputs",
    # evaluation
    "EvalConfig", "EvalReport", "EvalResult", "PoseEstimate", "read_results", "write_results",
    # the errors a bad input raises (one line naming the file and the problem)
    "DataError", "JobError", "RenderError",
]
