"""A resumed render checks the frames it skips: a frame whose file was deleted, truncated or replaced since its
done marker was written is rendered again (the same bytes: renders are deterministic by seed), not trusted and
called complete."""
from __future__ import annotations

import json
import logging
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from texpose.data.bop import read_scene_gt
from texpose.render.spec import RenderSettings, job_from_dict
from texpose.render.writer import ChunkWriter, incomplete_frames


def _frame_files(chunk: Path, im: int) -> dict[str, bytes]:
    return {f"{d.name}/{p.name}": p.read_bytes() for d in sorted(chunk.iterdir()) if d.is_dir() and d.name != ".done"
            for p in sorted(d.glob(f"{im:06d}[._]*"))}


@pytest.mark.blender
def test_a_deleted_or_truncated_frame_is_rendered_again(tiny_job, lmo_root, caplog):
    from texpose.render.jobfiles import PACKAGE_PARENT, worker_command
    from texpose.render.runner import run_job

    d = tiny_job([{"path": str(lmo_root / "models" / "obj_000009.ply"), "obj_id": 9}], num_frames=3,
                 name="resume", crop={"enabled": True, "size": 40})
    job = job_from_dict(d).validate()
    run_job(job, progress=False)
    chunk = job.out_path / "train_pbr" / "000000"
    before = {im: _frame_files(chunk, im) for im in range(3)}
    assert all(f"rgb/{im:06d}.png" in before[im] and f"coords/{im:06d}.exr" in before[im] for im in range(3))
    marker = json.loads((chunk / ".done" / "000001.json").read_text())
    assert marker["files"]["rgb/000001.png"] == len(before[1]["rgb/000001.png"])  # what a resume checks
    t0 = (chunk / "rgb" / "000000.png").stat().st_mtime_ns
    # frame 1's photo deleted, frame 2's visible mask cut in half
    (chunk / "rgb" / "000001.png").unlink()
    m2 = chunk / "mask_visib" / "000002_000000.png"
    m2.write_bytes(before[2]["mask_visib/000002_000000.png"][: len(before[2]["mask_visib/000002_000000.png"]) // 2])
    # a Ray task's worker, whose chunk holds the driver's markers without their files, trusts them: nothing rendered
    cmd = worker_command(job.out_path / "job.json", 0, 1, trust_markers=True)
    r = subprocess.run(cmd, cwd=PACKAGE_PARENT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "shard 0: 3 frames, 3 already done" in r.stdout, r.stdout + r.stderr
    with caplog.at_level(logging.WARNING):
        run_job(job, progress=False)
    assert "2 frame(s) of an earlier run marked done are incomplete and are rendered again" in caplog.text
    assert str(chunk / "rgb" / "000001.png") + ": missing" in caplog.text
    log = (job.out_path / "logs" / "shard_000000.log").read_text()
    assert "3 frames, 1 already done" in log  # the rerun's worker: frames 1 and 2 again
    assert (chunk / "rgb" / "000000.png").stat().st_mtime_ns == t0  # the complete frame is kept
    for im in (1, 2):  # rendered again, byte for byte the first render
        after = _frame_files(chunk, im)
        assert sorted(after) == sorted(before[im])
        for name, data in before[im].items():
            assert after[name] == data, name
    assert sorted(read_scene_gt(chunk / "scene_gt.json")) == [0, 1, 2]
    assert incomplete_frames(chunk, job.render) == {}


def _png(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


def test_markers_of_earlier_versions_are_checked_by_the_files_they_imply(tmp_path):
    """A marker without file sizes (written before they were recorded): its frame's files must all be there and
    its PNGs end as PNGs end; a marker that cannot be read is no frame either."""
    from texpose.render.jobfiles import drop_incomplete_frames

    s = RenderSettings(coords=False)
    w = ChunkWriter(tmp_path / "train_pbr" / "000000", s)
    img = _png(np.full((8, 8, 3), 100, np.uint8))
    for im in range(3):
        for rel in w.frame_files(im, 1):
            (w.dir / rel).parent.mkdir(exist_ok=True)
            (w.dir / rel).write_bytes(img)
        (w.marker(im)).write_text(json.dumps({"im_id": im, "scene_gt": [{"obj_id": 1}]}))
    assert all(w.is_done(im) for im in range(3)) and incomplete_frames(w.dir, s) == {}
    (w.dir / "mask" / "000001_000000.png").write_bytes(img[:-5])  # truncated
    (w.dir / "depth" / "000002.png").unlink()
    assert not w.is_done(1) and not w.is_done(2) and w.is_done(0)
    assert ChunkWriter(w.dir, s, check_files=False).is_done(2)  # a Ray task's worker: the marker alone
    bad = incomplete_frames(w.dir, s)
    assert bad == {1: f"{w.dir / 'mask' / '000001_000000.png'}: truncated",
                   2: f"{w.dir / 'depth' / '000002.png'}: missing"}
    w.marker(0).write_text("{not json")
    job = job_from_dict({"objects": [{"path": "m.ply", "obj_id": 1}], "out_dir": str(tmp_path),
                         "render": {"coords": False}})
    dropped = drop_incomplete_frames(job)
    assert sorted(dropped[0]) == [0, 1, 2] and "unreadable done marker" in dropped[0][0]
    assert not list(w.done_dir.glob("*.json"))  # rendered again at the next run
