"""Jobs: shards in subprocesses, crash reports, resume, seed-determinism, the CLI."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from texpose.data.bop import read_scene_gt, read_scene_gt_info
from texpose.data.io import read_image, read_json
from texpose.render.runner import RenderError, run_job
from texpose.render.spec import job_from_dict

pytestmark = pytest.mark.blender
REPO = Path(__file__).resolve().parents[2]


def _images(root: Path) -> dict[int, dict[str, np.ndarray]]:
    out = {}
    for chunk in sorted((root / "train_pbr").iterdir()):
        for p in sorted((chunk / "rgb").glob("*.png")):
            im = int(p.stem)
            out[im] = {"rgb": read_image(p), "depth": read_image(chunk / "depth" / p.name),
                       "mask": read_image(chunk / "mask_visib" / f"{im:06d}_000000.png")}
    return out


def test_crash_resume_and_sharding(tiny_job, lmo_root, monkeypatch):
    objs = [{"path": str(lmo_root / "models" / "obj_000005.ply"), "obj_id": 5, "material": {"kind": "pbr"}}]
    d = tiny_job(objs, num_frames=4, name="a", crop={"enabled": True, "size": 48},
                 recipe={"name": "hdri"})
    job = job_from_dict(d).validate()
    # a Blender crash at frame 2: a clear error naming the shard, the frame and the log
    monkeypatch.setenv("TEXPOSE_RENDER_CRASH_AT", "2")
    with pytest.raises(RenderError, match=r"shard 0 .* at frame 2 \(image id 2\); see the log .*shard_000000\.log"):
        run_job(job, progress=False)
    chunk = job.out_path / "train_pbr" / "000000"
    assert sorted(p.stem for p in (chunk / ".done").glob("*.json")) == ["000000", "000001"]
    assert not list((chunk / "rgb").glob("000002*"))
    # resume: done frames are kept, the rest rendered
    monkeypatch.delenv("TEXPOSE_RENDER_CRASH_AT")
    t_before = (chunk / "rgb" / "000000.png").stat().st_mtime_ns
    run_job(job, progress=False)
    assert (chunk / "rgb" / "000000.png").stat().st_mtime_ns == t_before
    log = (job.out_path / "logs" / "shard_000000.log").read_text()
    assert "4 frames, 2 already done" in log
    assert sorted(read_scene_gt(chunk / "scene_gt.json")) == [0, 1, 2, 3]
    # the same job in 3 shards, 2 at a time: the same images
    d3 = dict(d, out_dir=str(Path(d["out_dir"]).parent / "b"), shards=3, workers=2)
    run_job(job_from_dict(d3).validate(), progress=False)
    a, b = _images(job.out_path), _images(Path(d3["out_dir"]))
    assert sorted(a) == sorted(b) == [0, 1, 2, 3]
    for im in a:
        for k in ("rgb", "depth", "mask"):
            assert np.array_equal(a[im][k], b[im][k]), (im, k)
    assert len(list((Path(d3["out_dir"]) / "train_pbr").iterdir())) == 3  # one BOP chunk per shard


def test_cli_rerender_given_poses(lmo_root, tmp_path):
    """`texpose render --models --poses --cameras --out` on two LM-O images (at 1/4 size)."""
    sc = lmo_root / "test" / "000002"
    gt, cams = json.loads((sc / "scene_gt.json").read_text()), json.loads((sc / "scene_camera.json").read_text())
    keep = ["3", "8"]
    for k in keep:
        K = np.array(cams[k]["cam_K"]).reshape(3, 3)
        K[:2] *= 0.25
        K[:2, 2] -= 0.375  # pixel-centre convention: u' = (u + 0.5) / 4 - 0.5
        cams[k]["cam_K"] = K.reshape(-1).tolist()
    (tmp_path / "scene_gt.json").write_text(json.dumps({k: gt[k] for k in keep}))
    (tmp_path / "scene_camera.json").write_text(json.dumps({k: cams[k] for k in keep}))
    out = tmp_path / "rerender"
    r = subprocess.run([sys.executable, "-m", "texpose.render.cli", "render", "--models", str(lmo_root / "models"),
                        "--poses", str(tmp_path / "scene_gt.json"), "--cameras", str(tmp_path / "scene_camera.json"),
                        "--out", str(out), "--width", "160", "--height", "120", "--samples", "1", "--threads", "1",
                        "--no-progress", "--contact-sheet"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    chunk = out / "test" / "000000"
    infos = read_scene_gt_info(chunk / "scene_gt_info.json")
    assert sorted(infos) == [3, 8] and len(infos[3]) == 8
    ref = read_scene_gt_info(sc / "scene_gt_info.json")
    n = 0
    for im in (3, 8):  # every amodal box at 1/4 scale agrees with BOP's (x, y, w, h) within ~1 px
        assert len(infos[im]) == len(ref[im])
        for a, b in zip(infos[im], ref[im]):
            if b.bbox_obj[2] <= 0:
                continue
            np.testing.assert_allclose(a.bbox_obj, np.array(b.bbox_obj) / 4, atol=1.5, err_msg=f"image {im}")
            n += 1
    assert n >= 14
    assert (out / "contact_sheet.png").is_file() and (out / "job.json").is_file()
    assert read_json(out / "run_info_render.json")["seed"] == 0
    assert (chunk / "mask" / "000008_000007.png").is_file()


def test_cli_reports_bad_job(tmp_path):
    p = tmp_path / "job.json"
    p.write_text(json.dumps({"objects": [{"path": "missing.ply", "obj_id": 1}], "out_dir": "o"}))
    r = subprocess.run([sys.executable, "-m", "texpose.render.cli", "render", str(p)], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "missing.ply not found" in r.stderr


def test_killed_runner_leaves_no_blender_and_resumes(tiny_job, lmo_root, tmp_path):
    """SIGKILL to `texpose render` (no chance to clean up): its Blender worker dies with it (parent-death
    signal) and a rerun renders the rest."""
    import os
    import signal
    import time

    d = tiny_job([{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}], num_frames=40,
                 name="killed", crop={"enabled": True, "size": 48}, recipe={"name": "hdri"})
    job_file = tmp_path / "job.json"
    job_file.write_text(json.dumps(d))
    p = subprocess.Popen([sys.executable, "-m", "texpose.cli", "render", str(job_file), "--no-progress"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = Path(d["out_dir"])
    t0 = time.time()
    while not list(out.glob("train_pbr/*/.done/*.json")) and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.1)
    workers = subprocess.run(["pgrep", "-f", f"blender.worker {out}"], capture_output=True, text=True).stdout.split()
    assert workers, "no worker seen rendering"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    time.sleep(1.0)
    left = [w for w in workers if Path(f"/proc/{w}").exists()
            and "blender.worker" in Path(f"/proc/{w}/cmdline").read_bytes().decode(errors="replace")]
    assert not left, "Blender worker left running after its runner was killed"
    done = {m.stem for m in out.glob("train_pbr/*/.done/*.json")}
    assert 0 < len(done) < 40
    run_job(job_from_dict(d).validate(), progress=False)
    # the rerun's finalize drops a marker's temporary file that the kill may have left
    assert len(list(out.glob("train_pbr/*/rgb/*.png"))) == len(list(out.glob("train_pbr/*/.done/*"))) == 40


def test_finalize_ignores_a_killed_marker_write(tmp_path):
    """A kill during a done marker's atomic write leaves its hidden temporary file (complete or not): it is no
    frame, is not counted, and finalize removes it (as the other folders' temporary files)."""
    from texpose.render.jobfiles import count_done
    from texpose.render.spec import RenderSettings
    from texpose.render.writer import ChunkWriter, done_markers

    w = ChunkWriter(tmp_path / "train_pbr" / "000000", RenderSettings())
    (w.done_dir / ".000003.x1y2.tmp.json").write_text('{"im_id": 3, "scene_ca')  # cut mid-write
    (w.dir / "rgb").mkdir()
    (w.dir / "rgb" / "000003.png").write_bytes(b"")  # the frame's image, renamed before the kill
    assert done_markers(w.done_dir) == []
    job = job_from_dict({"objects": [{"path": "m.ply", "obj_id": 1}], "out_dir": str(tmp_path)})
    assert count_done(job) == 0
    assert w.finalize() == 0
    assert not list(w.done_dir.iterdir()) and not list((w.dir / "rgb").iterdir())
