"""The wheel carries everything texpose reads at run time: build it, install it apart from the source tree,
and from an empty folder render a scene recipe, bake a texture and check that its report has the 3D viewer.

The .venv holds texpose in editable mode (a finder on ``sys.meta_path`` that maps ``texpose`` to this
checkout). It comes after the ordinary path finder, so the wheel's copy on PYTHONPATH wins; the tests check
that, in the subprocesses themselves, rather than trust it. The wheel is built from a copy of what setuptools
reads (pyproject.toml, README.md, texpose/), so neither a stale ``build/lib`` nor a stale
``texpose.egg-info/SOURCES.txt`` of the checkout can put into it a file the sources do not give it, and the
checkout gets no ``build/``.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.blender]

REPO = Path(__file__).resolve().parents[1]
RECIPES = ("black", "plain", "hdri", "images", "room", "physics")
VIEWER = "texpose/report/vendor/model-viewer.min.js"  # fetched by `make` (git-ignored), as in the Makefile
# the files beside the package that the build reads (pyproject.toml names README.md as the readme)
BUILD_INPUTS = ("pyproject.toml", "README.md", "setup.py", "setup.cfg", "MANIFEST.in", "LICENSE")

PROBE = """
import json, texpose, texpose.render.recipes as r, texpose.report.html as h
print(json.dumps({"texpose": texpose.__file__, "recipes": str(r.SCENES_DIR), "vendor": str(h.VENDOR),
                  "viewer": h.viewer_available()}))
"""


def _setuptools_builds_it() -> bool:
    """Whether this environment's setuptools can build the wheel without an isolated build environment
    (pyproject.toml's build-system: setuptools>=77; `make` installs it into the .venv)."""
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77


def _check(p: subprocess.CompletedProcess, what: str) -> subprocess.CompletedProcess:
    assert p.returncode == 0, f"{what} failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO / "texpose", src / "texpose", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for f in BUILD_INPUTS:
        if (REPO / f).is_file():
            shutil.copy2(REPO / f, src / f)
    # without --no-build-isolation pip fetches setuptools from PyPI into a throw-away environment
    iso = ["--no-build-isolation"] if _setuptools_builds_it() else []
    _check(subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", *iso, "-w", str(tmp / "dist"),
                           str(src)], capture_output=True, text=True, timeout=300), "pip wheel")
    (whl,) = (tmp / "dist").glob("texpose-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """(site, env, cwd): the wheel installed into ``site`` (no dependencies: the .venv's serve), the environment
    that puts it first on the path, and an empty working folder."""
    tmp = tmp_path_factory.mktemp("installed")
    site = tmp / "site"
    _check(subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                           str(wheel)], capture_output=True, text=True, timeout=300), "pip install --target")
    cwd = tmp / "empty"
    cwd.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site), OMP_NUM_THREADS="1", TEXPOSE_CACHE=str(tmp / "cache"),
               PYTHONNOUSERSITE="1")
    p = _check(subprocess.run([sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True, text=True,
                              timeout=120), "import texpose")
    where = json.loads(p.stdout.strip().splitlines()[-1])
    # the wheel's copy, not the checkout's (the editable finder must not win), and its data beside it
    for k in ("texpose", "recipes", "vendor"):
        assert Path(where[k]).is_relative_to(site) and not Path(where[k]).is_relative_to(REPO), (k, where)
    assert (site / "bin" / "texpose").is_file(), "the wheel's console script"
    return site, env, cwd, where


def test_wheel_holds_the_recipes(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    want = {f"texpose/render/blender_scenes/{r}.json" for r in RECIPES} | {"texpose/render/blender_scenes/README.md"}
    assert want <= names, sorted(want - names)
    assert not any(n.startswith("blender_scenes/") for n in names)


def test_wheel_holds_the_viewer(wheel):
    if not (REPO / VIEWER).is_file():
        if shutil.which("npm") is None:
            pytest.skip(f"{VIEWER} absent and npm not found, so `make` could not fetch it: its wheel has no 3D "
                        "viewer (its reports show the static image; test_installed_bake_report checks that)")
        pytest.fail(f"{VIEWER} absent: `make test` fetches it before the tests (or: make {VIEWER})")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {VIEWER, "texpose/report/vendor/LICENSE.model-viewer"} <= names


def test_installed_render(installed, lmo_root, tmp_path):
    """``texpose render`` of the hdri recipe, from the wheel's console script: one 160x120 frame of the LM-O
    duck at its GT pose in image 3, 2 samples."""
    site, env, cwd, _ = installed
    cam = json.loads((lmo_root / "test" / "000002" / "scene_camera.json").read_text())["3"]
    K = [v * 0.25 for v in cam["cam_K"][:8]] + [1.0]  # 640x480 -> 160x120
    gt = [g for g in json.loads((lmo_root / "test" / "000002" / "scene_gt.json").read_text())["3"] if g["obj_id"] == 9]
    (tmp_path / "scene_camera.json").write_text(json.dumps({"3": {"cam_K": K, "depth_scale": 1.0}}))
    (tmp_path / "scene_gt.json").write_text(json.dumps({"3": gt}))
    out = tmp_path / "render"
    _check(subprocess.run([str(site / "bin" / "texpose"), "render", "--models", str(lmo_root / "models"),
                           "--poses", str(tmp_path / "scene_gt.json"), "--cameras", str(tmp_path / "scene_camera.json"),
                           "--out", str(out), "--recipe", "hdri", "--samples", "2", "--width", "160", "--height", "120",
                           "--threads", "1", "--no-progress"], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300), "texpose render")
    job = json.loads((out / "job.json").read_text())
    assert job["recipe"]["name"] == "hdri"
    scene = out / "test" / "000000"
    assert (scene / "rgb" / "000003.png").is_file()
    info = json.loads((scene / "scene_gt_info.json").read_text())["3"][0]
    assert info["px_count_visib"] > 50, info  # the duck is in view: the labels were rendered too


def test_installed_bake_report(installed, lmo_root, tmp_path):
    """``texpose bake`` of the LM-O duck from 2 photos at tiny sizes; its report.html inlines the viewer the
    wheel carries (or, from a wheel without one, says so and shows the static image)."""
    site, env, cwd, where = installed
    out = tmp_path / "bake"
    _check(subprocess.run([str(site / "bin" / "texpose"), "bake", "--dataset", str(lmo_root), "--scene-id", "2",
                           "--obj-id", "9", "--images", "3,8", "--pretrain-iters", "10", "--iters", "5",
                           "--resolution", "64", "--crop-size", "64", "--batch-images", "2", "--threads", "1",
                           "--out", str(out)], cwd=cwd, env=env, capture_output=True, text=True, timeout=600),
           "texpose bake")
    assert (out / "obj_000009.glb").is_file()
    doc = (out / "report.html").read_text()
    if where["viewer"]:
        assert '<script type="module" id="model-viewer-code">' in doc and 'customElements.define("model-viewer"' in doc
        assert '<model-viewer src="obj_000009.glb"' in doc and 'data-model="loading"' in doc
    else:
        assert (REPO / VIEWER).is_file() is False, "the source tree has the viewer but the installed wheel has not"
        assert "the 3D viewer is not installed" in doc and str(site) in doc and 'data-model="error"' in doc
