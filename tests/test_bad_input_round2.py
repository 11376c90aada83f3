"""Bad input, round two (issue 53, item 5): each gets one line naming the file or argument and the problem, exit
non-zero and no traceback, before any work: photos of another size than camera.json, a missing model of
``render --models``, absurd image and atlas sizes, a render job's ranges and counts, ``gt-masks --images`` of
images the scene lacks, a full disk, Ctrl-C, id lists (``@FILE``; a bare value is always ids; empty), the
mode of the ``.usda`` export and devices this machine does not have. (The render resume's checks of the
frames it skips: tests/render/test_resume_checks.py.)"""
from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from texpose.cli import main
from texpose.data.io import DataError, atomic_path, parse_id_list


def one_line_error(capsys, *needles: str) -> str:
    """The command's stderr: one line (after any blank one), no traceback, naming every needle."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# ---------------------------------------------------------------- photo size
def small_dataset(lmo_root: Path, root: Path, scale: float = 0.5) -> Path:
    """A BOP dataset of LM-O's image 3 of scene 2, the photo resized by ``scale`` but camera.json and cam_K
    left at 640 x 480 (a user's resized photos)."""
    src = lmo_root / "test" / "000002"
    sd = root / "test" / "000002"
    (sd / "rgb").mkdir(parents=True)
    shutil.copy2(lmo_root / "camera.json", root / "camera.json")
    (root / "models").symlink_to(lmo_root / "models")
    for name in ("scene_gt.json", "scene_camera.json"):
        d = json.loads((src / name).read_text())
        (sd / name).write_text(json.dumps({"3": d["3"]}))
    img = cv2.imread(str(src / "rgb" / "000003.png"))
    cv2.imwrite(str(sd / "rgb" / "000003.png"), cv2.resize(img, None, fx=scale, fy=scale))
    return root


def test_a_photo_of_another_size_than_camera_json(lmo_root, tmp_path, capsys):
    from texpose.data import BopDataset
    from texpose.data.bop import BopScene
    from texpose.data.results import PoseEstimate, write_results

    root = small_dataset(lmo_root, tmp_path / "ds")
    photo = root / "test" / "000002" / "rgb" / "000003.png"
    for scene in (BopDataset(root).scene(2), BopScene(root / "test" / "000002")):  # a scene alone finds it too
        with pytest.raises(DataError, match=r"000003\.png: 320 x 240 pixels, the dataset's camera\.json says "
                                            r"640 x 480"):
            scene.rgb(3)
    # a stage that reads photos: one line naming the photo, its size and camera.json's, exit 1
    gt = BopDataset(root).scene(2).gt[3][0]
    write_results(tmp_path / "r.csv", [PoseEstimate(2, 3, gt.obj_id, 1.0, gt.T_m2c)])
    rc = main(["overlay", "--dataset", str(root), "--results", str(tmp_path / "r.csv"), "--scene-id", "2",
               "--out", str(tmp_path / "ov")])
    assert rc == 1
    one_line_error(capsys, str(photo), "320 x 240", "640 x 480", str(root / "camera.json"))
    assert not (tmp_path / "ov" / "000003.png").exists()
    # the right size reads as before
    cv2.imwrite(str(photo), cv2.imread(str(lmo_root / "test" / "000002" / "rgb" / "000003.png")))
    assert BopDataset(root).scene(2).rgb(3).shape == (480, 640, 3)


# ---------------------------------------------------------------- render: a missing model, job values, sizes
def test_render_models_missing_one_is_an_error(lmo_root, tmp_path, capsys):
    """`render --models DIR` without the model of an object of --poses: an error naming the file (the object
    was left out of the renders and their scene_gt without a word)."""
    models = tmp_path / "models"
    models.mkdir()
    for p in (lmo_root / "models").glob("obj_*.ply"):
        if p.name != "obj_000005.ply":
            (models / p.name).symlink_to(p)
    sc = lmo_root / "test" / "000002"
    out = tmp_path / "out"
    rc = main(["render", "--models", str(models), "--poses", str(sc / "scene_gt.json"), "--cameras",
               str(sc / "scene_camera.json"), "--images", "3", "--out", str(out), "--no-progress"])
    assert rc == 1
    one_line_error(capsys, str(models / "obj_000005.ply"), "model not found", "object 5")
    assert not out.exists()


def write_job(tmp_path: Path, lmo_root: Path, **over) -> Path:
    d = {"objects": [{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}],
         "out_dir": str(tmp_path / "out"), "num_frames": 2, "camera": {"width": 96, "height": 80}}
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v} if isinstance(v, dict) else v
    p = tmp_path / "job.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("over, needles", [
    ({"camera": {"fx_range": [-500.0, 600.0]}}, ["camera.fx_range", "> 0", "-500"]),
    ({"camera": {"fx_range": [600.0, 500.0]}}, ["camera.fx_range", "lo > hi"]),
    ({"camera": {"width": 100000, "height": 100000}}, ["camera", "16384", "100000x100000"]),
    ({"camera": {"c_jitter_px": -1.0}}, ["camera.c_jitter_px", ">= 0"]),
    ({"crop": {"enabled": True, "size": 100000}}, ["crop.size", "16384"]),
    ({"crop": {"pad_scale": 0.0}}, ["crop.pad_scale", "> 0"]),
    ({"render": {"supersample": 5}, "camera": {"width": 4000, "height": 3000}}, ["supersample 5", "16384"]),
    ({"pose": {"random": {"elevation_deg": [-120.0, 10.0]}}}, ["pose.random.elevation_deg", "[-90, 90]"]),
    ({"pose": {"random": {"objects_per_frame": 0}}}, ["pose.random.objects_per_frame", ">= 1"]),
    ({"pose": {"random": {"spacing": -1.0}}}, ["pose.random.spacing", "> 0"]),
    ({"pose": {"depth_frac": 2.0}}, ["pose.depth_frac", "[0, 1)"]),
    ({"pose": {"rot_deg": -3.0}}, ["pose.rot_deg", ">= 0"]),
    ({"render": {"jpeg_quality": 101}}, ["render.jpeg_quality", "0 .. 100"]),
    ({"render": {"threads": -2}}, ["render.threads", ">= 0"]),
    ({"render": {"max_bounces": -1}}, ["render.max_bounces", ">= 0"]),
    ({"render": {"adaptive_threshold": -0.1}}, ["render.adaptive_threshold", ">= 0"]),
    ({"seed": -1}, ["seed", "0 .. 2^63"]),
    ({"num_frames": -3}, ["num_frames", ">= 0"]),
])
def test_render_job_values_are_checked(lmo_root, tmp_path, capsys, over, needles):
    """Every range and count of a job, as its other keys: one line naming the job file and the key, nothing
    written (camera.fx_range < 0 went into scene_camera.json; 100000 x 100000 hung in Blender)."""
    job = write_job(tmp_path, lmo_root, **over)
    rc = main(["render", str(job), "--no-progress"])
    assert rc == 1
    one_line_error(capsys, str(job), *needles)
    assert not (tmp_path / "out").exists()


def test_render_size_flags_are_checked(lmo_root, tmp_path, capsys):
    sc = lmo_root / "test" / "000002"
    rc = main(["render", "--models", str(lmo_root / "models"), "--poses", str(sc / "scene_gt.json"), "--cameras",
               str(sc / "scene_camera.json"), "--images", "3", "--width", "100000", "--height", "100000",
               "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 1
    one_line_error(capsys, "width/height must be <= 16384", "100000x100000")
    assert not (tmp_path / "out").exists()


def test_the_defaults_of_a_job_still_validate(lmo_root, tmp_path):
    from texpose.render.spec import load_job

    job = load_job(write_job(tmp_path, lmo_root, camera={"fx_range": [500.0, 600.0], "c_jitter_px": 2.0},
                             crop={"enabled": True, "size": 64, "scale_jitter": 0.1, "shift_jitter": 0.05}))
    assert job.camera.fx_range == (500.0, 600.0)


# ---------------------------------------------------------------- bake: the atlas resolution
@pytest.mark.parametrize("res", ["0", "-64", "100000", "8"])
def test_bake_resolution_limits(tmp_path, capsys, res):
    """--resolution 0 meant "auto", -64 a traceback, 100000 a 149 GiB MemoryError: each is refused at once,
    saying the limits, before any photo is rendered or anything allocated."""
    out = tmp_path / "bake"
    rc = main(["bake", "--resolution", res, "--out", str(out)])
    assert rc == 1
    one_line_error(capsys, f"--resolution {res}", "16 .. 16384")
    assert not out.exists()


def test_bake_texture_checks_its_resolution():
    from texpose.bake.bake import BakeConfig, BakeError, bake_texture

    for res in (0, -64, 100000, 2.5):
        with pytest.raises(BakeError, match=r"bake resolution: .*(16 \.\. 16384|not an integer)"):
            bake_texture(None, None, BakeConfig(resolution=res))  # before it touches the mesh


# ---------------------------------------------------------------- gt-masks --images of images the scene lacks
def test_gt_masks_of_an_image_the_scene_lacks(lmo_root, tmp_path, capsys):
    rc = main(["gt-masks", "--dataset", str(lmo_root), "--scene-id", "2", "--images", "3,4", "--out",
               str(tmp_path / "m")])
    assert rc == 1
    one_line_error(capsys, str(lmo_root / "test" / "000002" / "scene_gt.json"), "no image 4", "--images")
    assert not (tmp_path / "m").exists()  # checked before image 3 was done


# ---------------------------------------------------------------- id lists
def test_a_bare_value_is_ids_and_at_names_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("8").write_text("3, 17\n")  # a file named like an id: never read for a bare value
    assert parse_id_list("8") == [8]
    assert parse_id_list("@8") == [3, 17]
    Path("ids.txt").write_text("4\n9\n")
    assert parse_id_list("@ids.txt") == [4, 9]
    assert parse_id_list("@" + str(tmp_path / "ids.txt")) == [4, 9]
    with pytest.raises(DataError, match=r"--images @nope\.txt: file not found"):
        parse_id_list("@nope.txt", "--images")
    Path("bad.txt").write_text("3 x\n")
    with pytest.raises(DataError, match=r"--images @bad\.txt: 'x' is not an integer id"):
        parse_id_list("@bad.txt", "--images")
    Path("empty.txt").write_text("\n")
    with pytest.raises(DataError, match=r"@empty\.txt: the file holds no ids"):
        parse_id_list("@empty.txt", "--images")
    for empty in ("", " ", ","):
        with pytest.raises(DataError, match="--images is empty"):
            parse_id_list(empty, "--images")


def test_empty_images_is_an_error(lmo_root, tmp_path, capsys):
    rc = main(["gt-masks", "--dataset", str(lmo_root), "--scene-id", "2", "--images", "", "--out", str(tmp_path)])
    assert rc == 1
    one_line_error(capsys, "--images is empty")


def test_a_config_file_id_list_may_name_a_file(tmp_path):
    """Config files keep their documented forms: "3,8,17", a list, a file of ids (relative to the config's
    folder), and now "@FILE" as on the command line."""
    from dataclasses import dataclass

    from texpose.config import from_dict

    @dataclass
    class C:
        ids: list[int] | None = None

    (tmp_path / "train.txt").write_text("3 8\n")
    for v in ("train.txt", "@train.txt", "3,8", [3, 8]):
        assert from_dict(C, {"ids": v}, "c.yaml", tmp_path).ids == [3, 8], v
    assert from_dict(C, {"ids": ""}, "c.yaml", tmp_path).ids == []
    with pytest.raises(DataError, match=r"c\.yaml: ids @.*nope\.txt: file not found"):
        from_dict(C, {"ids": "@nope.txt"}, "c.yaml", tmp_path)


# ---------------------------------------------------------------- a full disk, Ctrl-C
def full_disk(monkeypatch, folder: Path) -> Path:
    """``folder`` as on a disk without a free block (what a write that failed on a full disk sees there)."""
    real = os.statvfs

    class Full:
        f_bavail = f_bfree = 0
        f_frsize = 4096

    monkeypatch.setattr(os, "statvfs", lambda p: Full() if Path(p) == folder else real(p))
    return folder


def test_a_full_disk_is_named_by_the_atomic_writes(tmp_path, monkeypatch):
    """torch.save on a full disk raises RuntimeError('... unexpected pos ...'), USD a pxr.Tf.ErrorException,
    a plain write an OSError without the file name: each becomes OSError(ENOSPC) naming the file, and no
    temporary file is left."""
    import torch

    d = full_disk(monkeypatch, tmp_path / "full")
    d.mkdir()
    for exc in (RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598"),
                Exception("Error in 'ArFilesystemWritableAsset::Write': 'Error occurred writing file: No space "
                          "left on device'"),
                OSError(errno.ENOSPC, "No space left on device")):
        with pytest.raises(OSError) as e:
            with atomic_path(d / "texture.pt") as tmp:
                torch.save({"a": torch.zeros(4)}, tmp)
                raise exc
        assert e.value.errno == errno.ENOSPC and e.value.filename == str(d / "texture.pt"), e.value
        assert not list(d.iterdir())
    # a failure with room on the disk stays what it is
    with pytest.raises(RuntimeError, match="unexpected pos"):
        with atomic_path(tmp_path / "texture.pt"):
            raise RuntimeError("unexpected pos 1 vs 2")


def test_a_full_disk_during_a_command_is_one_line(tmp_path, monkeypatch, capsys):
    """`texpose bake` (any command) on a full disk: one line naming the file, the problem and what was kept."""
    import torch

    out = full_disk(monkeypatch, tmp_path / "full")

    def bake_on_a_full_disk(args):
        with atomic_path(Path(args.out) / "texture.pt") as tmp:
            torch.save({"a": torch.zeros(4)}, tmp)
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")

    monkeypatch.setattr("texpose.pipeline.cli.run_bake", bake_on_a_full_disk)
    rc = main(["bake", "--out", str(out)])
    assert rc == 1
    one_line_error(capsys, "No space left on device", str(out / "texture.pt"), f"in {out} were kept",
                   "rerun the same command to resume")


def test_ctrl_c_is_one_line_and_exit_130(tmp_path, monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr("texpose.data.cli.run_gt_masks", interrupted)
    rc = main(["gt-masks", "--dataset", "D", "--scene-id", "2", "--out", str(tmp_path / "o")])
    assert rc == 130
    one_line_error(capsys, "texpose gt-masks: interrupted", f"in {tmp_path / 'o'} were kept",
                   "rerun the same command to resume")


# ---------------------------------------------------------------- the .usda's mode
@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_usd_export_has_the_mode_of_the_other_outputs(tmp_path, umask):
    from texpose.bake.export import TexturedMesh, export_texture
    from texpose.bake.usd import export_usd

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    tm = TexturedMesh(v, np.array([[0, 1, 2]]), np.tile([0, 0, 1.0], (3, 1)), v[:, :2], np.zeros((4, 4, 3), np.uint8))
    old = os.umask(umask)
    try:
        export_texture(tm, tmp_path / "obj.png")
        export_usd(tm, tmp_path / "obj.usda", "obj.png", tmp_path / "obj.usdz")
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert modes == dict.fromkeys(["obj.png", "obj.usda", "obj.usdz"], 0o666 & ~umask), modes


# ---------------------------------------------------------------- devices, first thing
def _no_cuda() -> bool:
    import torch

    return not torch.cuda.is_available()


@pytest.mark.skipif(not _no_cuda(), reason="this machine has CUDA")
def test_a_torch_device_this_machine_lacks_is_refused_first(tmp_path, capsys):
    """`texpose bake --device cuda` rendered the demo's 30 photos (a minute) before it found out."""
    for cmd in (["bake", "--device", "cuda", "--out", str(tmp_path / "b")],
                ["selfsup", "--device", "cuda", "--out", str(tmp_path / "s")],
                ["learn-texture", "--dataset", "D", "--scene-id", "2", "--obj-id", "1", "--poses", "P",
                 "--device", "cuda", "--out", str(tmp_path / "t")]):
        assert main(cmd) == 1, cmd
        one_line_error(capsys, "device 'cuda'", "no CUDA device")
    assert not list(tmp_path.iterdir())


NO_NVIDIA = not any(os.path.exists(p) for p in ("/proc/driver/nvidia/version", "/dev/nvidiactl", "/dev/dxg"))


@pytest.mark.skipif(not NO_NVIDIA, reason="this machine has an NVIDIA driver")
def test_a_blender_device_this_machine_lacks_is_refused_first(lmo_root, tmp_path, capsys):
    assert main(["bake", "--render-device", "optix", "--out", str(tmp_path / "b")]) == 1
    one_line_error(capsys, "--render-device optix", "no NVIDIA GPU driver")
    job = write_job(tmp_path, lmo_root)
    assert main(["render", str(job), "--device", "cuda", "--no-progress"]) == 1
    one_line_error(capsys, "--device cuda", "no NVIDIA GPU driver")
    assert not (tmp_path / "out").exists() and not (tmp_path / "b").exists()
