"""The Python API (texpose/api.py): the README's example runs; each command builds its typed config and calls the
public function (one code path); ``texpose.__version__`` and ``texpose --version``; ``import texpose`` is cheap."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from dataclasses import replace
from importlib import metadata
from pathlib import Path

import pytest

import texpose
import texpose.api  # noqa: F401 (imported before a test patches a function it re-exports, which it would keep)
from texpose.cli import main

REPO = Path(__file__).resolve().parents[1]


class Called(Exception):
    """Raised by a stand-in of a public function once it has recorded its arguments."""


def recorder(calls: list):
    def record(*args, **kwargs):
        calls.append((args, kwargs))
        raise Called

    return record


# ------------------------------------------------------------------ the README's example
def readme_example() -> str:
    """The first python code block of README.md's "## Python API" section."""
    text = (REPO / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "README.md's Python API section has no python code block"
    return blocks[0]


@pytest.fixture(scope="module")
def example(tmp_path_factory, lmo_root):
    """The README example run as a script in a fresh folder (its outputs relative to it, LM-O by TEXPOSE_LMO)."""
    cwd = tmp_path_factory.mktemp("api_example")
    script = cwd / "example.py"
    script.write_text(readme_example())
    env = dict(os.environ, TEXPOSE_LMO=str(lmo_root), OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, str(script)], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return cwd, p.stdout


@pytest.mark.slow
@pytest.mark.blender
def test_readme_example_runs(example):
    cwd, stdout = example
    out = cwd / "runs" / "api_example"
    scene = out / "photos" / "test" / "000000"
    assert len(list((scene / "rgb").glob("*.png"))) == 8 and (scene / "scene_gt_info.json").is_file()
    for name in ("obj_000009.ply", "obj_000009.obj", "obj_000009.mtl", "obj_000009.png", "obj_000009.glb",
                 "obj_000009.usda", "obj_000009_vc.ply", "report.json", "report.html"):
        assert (out / "duck" / name).is_file(), name
    # the printed paths are absolute, in the folder it ran in
    assert f"{out / 'duck' / 'obj_000009.glb'}" in stdout and f"{out / 'duck' / 'report.json'}" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["per_object"]["9"]["n"] == 8 and m["mean"]["add_s_recall"] == pytest.approx(0.5)
    assert "ADD(-S) recall: 0.5" in stdout


@pytest.mark.slow
@pytest.mark.blender
def test_learn_texture_on_the_example_photos(example, tmp_path, monkeypatch):
    """learn_texture at tiny sizes, relative paths from the current folder: the checkpoint it names loads."""
    from texpose.texture.field import load_texture_field

    cwd, _ = example
    monkeypatch.chdir(tmp_path)
    photos = os.path.relpath(cwd / "runs" / "api_example" / "photos", tmp_path)
    cfg = texpose.LearnConfig(pretrain=texpose.PretrainConfig(iters=3, n_views=4, view_size=16, progress=False),
                              train=texpose.TextureConfig(iters=3, batch_images=2, use_adv=False, use_reg=False,
                                                          progress=False), crop_size=32)
    inputs = texpose.LearnTextureInputs(dataset=photos, scene_id=0, obj_id=9, out="lt", images=[0, 1, 2],
                                        poses=f"{photos}/test/000000/scene_gt.json")
    res = texpose.learn_texture(inputs, cfg, threads=1, progress=False)
    assert res.out == tmp_path / "lt" and res.texture == tmp_path / "lt" / "texture.pt" and res.im_ids == [0, 1, 2]
    assert res.pretrain.is_file() and res.comparison_grid.is_file() and res.refined_poses is None
    load_texture_field(res.texture)


# ------------------------------------------------------------------ the CLI calls the public functions
def test_the_api_names_are_the_package_functions():
    import texpose.api as api
    from texpose.eval.api import evaluate_results
    from texpose.pipeline.api import bake_texture
    from texpose.render.api import render_job
    from texpose.texture.api import learn_texture

    assert sorted(api.__all__) == sorted(texpose._API_NAMES)
    assert (texpose.render_job, texpose.learn_texture, texpose.bake_texture, texpose.evaluate_results) == (
        render_job, learn_texture, bake_texture, evaluate_results)
    assert all(getattr(texpose, n) is getattr(api, n) for n in api.__all__)
    assert set(api.__all__) <= set(dir(texpose))
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        texpose.nothing  # noqa: B018


def test_render_cli_calls_render_job(lmo_root, tmp_path, monkeypatch):
    import argparse

    from texpose.render.cli import add_render_parser, job_from_args

    calls = []
    monkeypatch.setattr("texpose.render.api.render_job", recorder(calls))
    sc = lmo_root / "test" / "000002"
    argv = ["render", "--models", str(lmo_root / "models"), "--poses", str(sc / "scene_gt.json"), "--cameras",
            str(sc / "scene_camera.json"), "--images", "3,8", "--out", str(tmp_path / "r"), "--samples", "2",
            "--threads", "1", "--no-progress", "--contact-sheet"]
    with pytest.raises(Called):
        main(argv)
    (job,), kw = calls[0]
    ap = argparse.ArgumentParser()
    add_render_parser(ap.add_subparsers())
    assert job == job_from_args(ap.parse_args(argv))  # the typed job of the flags
    assert job.pose.im_ids == [3, 8] and job.render.samples == 2 and job.out_dir == str(tmp_path / "r")
    assert kw == {"threads": 1, "progress": False, "executor": "local", "ray_address": None, "shared_fs": False,
                  "contact_sheet": True}


def test_learn_texture_cli_calls_learn_texture(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr("texpose.texture.api.learn_texture", recorder(calls))
    with pytest.raises(Called):
        main(["learn-texture", "--dataset", "D", "--scene-id", "2", "--obj-id", "9", "--poses", "P.csv", "--out",
              str(tmp_path / "o"), "--images", "3,8", "--masks", "M", "--masks-from-poses", "--iters", "7",
              "--crop-size", "32", "--refine-poses", "--seed", "4", "--threads", "1", "--no-resume"])
    (inputs, cfg), kw = calls[0]
    assert inputs == texpose.LearnTextureInputs(dataset="D", scene_id=2, obj_id=9, poses="P.csv", out=str(tmp_path / "o"),
                                                masks="M", images=[3, 8], masks_from_poses=True)
    base = texpose.LearnConfig()
    assert cfg == replace(base, crop_size=32, train=replace(base.train, iters=7,
                                                            refine=replace(base.train.refine, enabled=True)))
    assert kw == {"device": "cpu", "seed": 4, "threads": 1, "resume": False}


def test_bake_cli_calls_bake_texture(tmp_path, monkeypatch):
    from texpose.pipeline.learn_bake import LearnBakeConfig

    calls = []
    monkeypatch.setattr("texpose.pipeline.api.bake_texture", recorder(calls))
    with pytest.raises(Called):  # the dataset mode: BakeInputs and a LearnBakeConfig
        main(["bake", "--dataset", "D", "--scene-id", "2", "--obj-id", "9", "--images", "3,8", "--poses", "P.json",
              "--out", str(tmp_path / "b"), "--iters", "5", "--resolution", "64", "--glb-frame", "bop",
              "--threads", "1"])
    (inputs, cfg), kw = calls[0]
    assert inputs == texpose.BakeInputs(dataset="D", scene_id=2, obj_id=9, out=str(tmp_path / "b"), poses="P.json",
                                        images=[3, 8])
    assert isinstance(cfg, LearnBakeConfig) and cfg.texture.train.iters == 5
    assert (cfg.bake.resolution, cfg.bake.glb_frame) == (64, "bop") and kw == {"threads": 1}
    with pytest.raises(Called):  # no --dataset: the demo's config
        main(["bake", "--out", str(tmp_path / "demo"), "--iters", "6", "--seed", "3"])
    (demo,), kw = calls[1]
    assert isinstance(demo, texpose.DemoConfig) and demo.out == str(tmp_path / "demo") and demo.seed == 3
    assert demo.learn.texture.train.iters == 6 and demo.learn.bake == texpose.DemoConfig().learn.bake
    assert kw == {"threads": None}


def test_eval_cli_calls_evaluate_results(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr("texpose.eval.api.evaluate_results", recorder(calls))
    with pytest.raises(Called):
        main(["eval", "--dataset", "D", "--results", "R.csv", "--scene-id", "2", "--images", "3,8", "--obj-ids", "9",
              "--bop19", "--out", str(tmp_path / "m.json")])
    (ds, res, cfg), kw = calls[0]
    assert (ds, res) == ("D", "R.csv")
    assert cfg == texpose.EvalConfig(scene_ids=[2], im_ids=[3, 8], obj_ids=[9], bop19=True)
    assert kw == {"out": str(tmp_path / "m.json"), "curves": None}


def test_eval_api_and_cli_agree(lmo_root, lmo_scene, tmp_path, monkeypatch, capsys):
    """The same estimates scored by `texpose eval` and by evaluate_results (a CSV, and a list of estimates, from
    the current folder's relative paths): the same metrics."""
    ims = [im for im in lmo_scene.image_ids if any(g.obj_id == 5 for g in lmo_scene.gt[im])][:4]
    ests = []
    for k, im in enumerate(ims):
        g = next(g for g in lmo_scene.gt[im] if g.obj_id == 5)
        T = g.T_m2c.copy()
        T[0, 3] += 30.0 * (k % 2)
        ests.append(texpose.PoseEstimate(2, im, 5, 1.0, T))
    monkeypatch.chdir(tmp_path)
    texpose.write_results("r.csv", ests)
    assert main(["eval", "--dataset", str(lmo_root), "--results", "r.csv", "--images", ",".join(map(str, ims)),
                 "--out", "cli.json"]) == 0
    cli = json.loads((tmp_path / "cli.json").read_text())
    cfg = texpose.EvalConfig(im_ids=ims)
    res = texpose.evaluate_results(lmo_root, "r.csv", cfg, out="api.json")
    assert res.out == tmp_path / "api.json" and json.loads(res.out.read_text()) == cli == res.metrics
    assert res.mean["add_s_recall"] == pytest.approx(0.5) and res.table() in capsys.readouterr().out
    listed = texpose.evaluate_results(os.path.relpath(lmo_root, tmp_path), ests, cfg)
    assert listed.metrics["per_object"] == cli["per_object"] and listed.metrics["results"] == "estimates"


# ------------------------------------------------------------------ the functions themselves (no Blender, no training)
def test_render_job_takes_paths_from_the_current_folder(lmo_root, tmp_path, monkeypatch):
    """A JobSpec's relative paths are relative to the current folder (its base_dir made absolute at the call), the
    job given is left as it was, ``out`` replaces out_dir; an invalid job fails before any rendering."""
    seen = []

    def run_job(job, **kw):
        seen.append((job, kw))
        return Path(job.out_path)

    monkeypatch.setattr("texpose.render.runner.run_job", run_job)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "models").symlink_to(lmo_root / "models")
    job = texpose.JobSpec(objects=[texpose.ObjectSpec(path="models/obj_000009.ply", obj_id=9)], out_dir="runs/r",
                          num_frames=2)
    assert texpose.render_job(job, threads=1) == tmp_path / "runs" / "r"
    ran, kw = seen[0]
    assert ran.base_dir == str(tmp_path) and ran.resolve(ran.objects[0].path).is_file() and job.base_dir == "."
    assert kw == {"threads": 1, "progress": True, "executor": "local", "ray_address": None, "shared_fs": False}
    assert texpose.render_job(job, out="elsewhere") == tmp_path / "elsewhere" and job.out_dir == "runs/r"
    # a job file: its paths relative to the file
    (tmp_path / "jobs").mkdir()
    (tmp_path / "jobs" / "job.json").write_text(json.dumps(
        {"objects": [{"path": "../models/obj_000009.ply", "obj_id": 9}], "out_dir": "out", "num_frames": 1}))
    assert texpose.render_job("jobs/job.json") == tmp_path / "jobs" / "out"
    with pytest.raises(texpose.JobError, match="num_frames"):
        texpose.render_job(replace(job, num_frames=-1))
    assert len(seen) == 3


def test_bake_texture_result_names_the_exports(tmp_path, monkeypatch):
    from texpose.pipeline.learn_bake import LearnBakeConfig

    out = tmp_path / "b"
    files = {"obj": [str(out / f"obj_000009.{e}") for e in ("obj", "mtl", "png")], "ply": [str(out / "obj_000009.ply")],
             "usd": [str(out / "obj_000009.usda"), str(out / "obj_000009.usdz")], "glb": [str(out / "obj_000009.glb")],
             "vc_ply": [str(out / "obj_000009_vc.ply")], "models_info": [str(out / "models_info.json")]}
    seen = []

    class Res:
        report = {"files": files, "atlas_resolution": 64}

    def run_learn_bake(inp, cfg):
        seen.append((inp, cfg))
        return Res()

    monkeypatch.setattr("texpose.pipeline.learn_bake.run_learn_bake", run_learn_bake)
    inp = texpose.BakeInputs(dataset="D", scene_id=2, obj_id=9, out=str(out))
    b = texpose.bake_texture(inp, threads=1)
    assert seen == [(inp, LearnBakeConfig())]
    assert (b.out, b.obj, b.mtl, b.png, b.ply, b.vc_ply, b.glb, b.usd, b.usdz, b.models_info, b.report) == (
        out, out / "obj_000009.obj", out / "obj_000009.mtl", out / "obj_000009.png", out / "obj_000009.ply",
        out / "obj_000009_vc.ply", out / "obj_000009.glb", out / "obj_000009.usda", out / "obj_000009.usdz",
        out / "models_info.json", out / "report.json")
    assert b.metrics is Res.report and b.atlas_resolution == 64 and b.report_html is None
    with pytest.raises(TypeError, match="BakeInputs, a DemoConfig or None"):
        texpose.bake_texture({"dataset": "D"})
    with pytest.raises(TypeError, match="LearnTextureInputs"):
        texpose.learn_texture(inp)


# ------------------------------------------------------------------ version, cheap import
def pyproject_version() -> str:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]


def test_version_is_the_package_metadata(monkeypatch):
    assert texpose.__version__ == metadata.version("texpose") == pyproject_version()

    def not_installed(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "version", not_installed)
    assert texpose._version() == pyproject_version()  # a source tree that was not installed


def test_texpose_version_flag(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"texpose {texpose.__version__}"
    p = subprocess.run([sys.executable, "-m", "texpose.cli", "--version"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == f"texpose {metadata.version('texpose')}", p.stderr


def test_import_texpose_imports_neither_torch_nor_blender():
    code = ("import sys, texpose; v = texpose.__version__; texpose.JobSpec; import texpose.api; "
            "print([m for m in ('torch', 'bpy') if m in sys.modules])")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr
