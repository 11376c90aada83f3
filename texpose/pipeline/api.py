"""Learn, bake and export a textured mesh: :func:`bake_texture`, what ``texpose bake`` runs and
``texpose.bake_texture`` is (the Python API, :mod:`texpose.api`)."""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

from .demo import DemoConfig
from .learn_bake import BakeInputs, LearnBakeConfig


@dataclass
class BakeOutputs:
    """The files :func:`bake_texture` wrote (absolute paths; None: a format that was not exported).

    The meshes are in mm: OBJ/MTL/PNG, the BOP PLY (``texture_u``/``texture_v``) and the vertex-coloured PLY
    in the BOP model frame, the GLB in glTF's frame (m, +Y up) unless ``bake.glb_frame`` is ``bop``, USD
    (``metersPerUnit`` 0.001, Z up). ``png`` is the atlas (side ``atlas_resolution`` texels)."""

    out: Path                   # the run's folder (the demo's exports are in OUT/baked)
    obj_id: int
    obj: Path | None
    mtl: Path | None
    png: Path | None
    ply: Path | None
    vc_ply: Path | None
    glb: Path | None
    usd: Path | None            # .usda
    usdz: Path | None
    models_info: Path | None
    report: Path                # OUT/report.json (its contents: ``metrics``)
    report_html: Path | None    # OUT/report.html
    metrics: dict               # report.json: PSNR (dB), pose refinement, timings (s), files, config
    atlas_resolution: int


def _outputs(out: Path, obj_id: int, files: dict[str, list[str]], metrics: dict, atlas: int) -> BakeOutputs:
    paths = [Path(p).absolute() for v in files.values() for p in v]
    stem = f"obj_{obj_id:06d}"

    def named(name: str) -> Path | None:
        return next((p for p in paths if p.name == name), None)

    out = out.absolute()
    html = out / "report.html"
    return BakeOutputs(out=out, obj_id=obj_id, obj=named(f"{stem}.obj"), mtl=named(f"{stem}.mtl"),
                       png=named(f"{stem}.png"), ply=named(f"{stem}.ply"), vc_ply=named(f"{stem}_vc.ply"),
                       glb=named(f"{stem}.glb"), usd=named(f"{stem}.usda"), usdz=named(f"{stem}.usdz"),
                       models_info=named("models_info.json"), report=out / "report.json",
                       report_html=html if html.is_file() else None, metrics=metrics, atlas_resolution=atlas)


def bake_texture(inputs: BakeInputs | DemoConfig | None = None, config: LearnBakeConfig | None = None, *,
                 threads: int | None = None) -> BakeOutputs:
    """Learn an object's texture from photos with rough poses, bake it into a UV atlas and export the
    textured mesh (OBJ/MTL/PNG, GLB, BOP PLY, vertex-coloured PLY, USD, models_info.json), with report.json,
    report.html and previews.

    ``inputs``: a :class:`~texpose.pipeline.learn_bake.BakeInputs` (a BOP scene, the object, its initial poses:
    a scene_gt-style JSON or a results CSV, None: the scene's GT; masks; images; paths relative to the current
    folder), learned with ``config`` (default :class:`~texpose.pipeline.learn_bake.LearnBakeConfig`) into
    ``inputs.out``. None or a :class:`~texpose.pipeline.demo.DemoConfig`: the embedded demo (offline; Blender
    photos of an object with a known texture, scored on held-out photos) into its ``out`` (default
    runs/bake_demo), ``config`` replacing the demo's sizes when given. ``threads``: torch and OpenCV threads
    of this process (None: every core).
    """
    from ..data.demo_object import OBJ_ID
    from ..runinfo import set_threads
    from .demo import run_demo
    from .learn_bake import run_learn_bake

    set_threads(threads)
    if isinstance(inputs, BakeInputs):
        res = run_learn_bake(inputs, config or LearnBakeConfig())
        return _outputs(Path(inputs.out), inputs.obj_id, res.report["files"], res.report,
                        res.report["atlas_resolution"])
    if inputs is not None and not isinstance(inputs, DemoConfig):
        raise TypeError(f"bake_texture: inputs must be BakeInputs, a DemoConfig or None, got {type(inputs).__name__}")
    demo = inputs or DemoConfig()
    if config is not None:
        demo = replace(demo, learn=config)
    rep = run_demo(demo)
    atlas = json.loads(Path(rep["learn_bake_report"]).read_text())["atlas_resolution"]
    return _outputs(Path(demo.out), OBJ_ID, rep["baked_files"], rep, int(atlas))
