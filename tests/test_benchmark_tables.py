"""The markdown tables of benchmarks/selfsup.py and selfsup_runs.py, from hand-made summaries (no run)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="module")
def bench(load_script):
    return load_script("benchmarks/selfsup.py")


def _m(add, re, z):
    return {"add_s_recall": add, "proj2d_recall": add / 2, "cm5deg5_recall": 0.0, "median_re_deg": re,
            "median_z_ratio": z}


def test_markdown_gain_means_and_per_loop(bench):
    summary = {"preset": "cpu", "threads": 2, "objects": {
        9: {"train_images": 61, "test_images": 61, "timings": {"texpose": {"pretrain": 900.0, "loop1/finetune": 600.0}},
            "methods": {"syn": {"metrics": _m(0.10, 20.0, 1.02)},
                        "texpose": {"metrics": _m(0.25, 12.0, 1.01),
                                    "per_loop": [{"loop": 1, "metrics": _m(0.20, 13.0, 1.015)},
                                                 {"loop": 2, "metrics": _m(0.25, 12.0, 1.01)}]}}},
        1: {"train_images": 62, "test_images": 61, "timings": {},
            "methods": {"syn": {"metrics": _m(0.30, 15.0, 0.98)}, "texpose": {"metrics": _m(0.30, 14.0, 0.99)}}}}}
    md = bench.markdown(summary, ["texpose"])
    lines = md.splitlines()
    duck = next(ln for ln in lines if ln.startswith("| 9 duck | 61/61 |"))
    assert "| 10.0 | 25.0 | 15.0 |" in duck and "15.0 | 55.5 | +40.5 |" in duck  # (a), (b), gain; the paper's
    mean = next(ln for ln in lines if ln.startswith("| mean |"))
    assert "| 20.0 | 27.5 | 7.5 |" in mean  # means over the two objects
    assert "**Per loop** ((a) is loop 0)" in md
    assert "| 9 duck | texpose | 1 | 20.0 | 10.0 | 0.0 | 13.0 | 1.015 |" in lines
    assert "| 9 duck | texpose | 2 | 25.0 | 12.5 | 0.0 | 12.0 | 1.010 |" in lines
    assert "| 9 | texpose | 900 | 600 | 1500 |" in lines  # wall time per stage, and the total
    # without loops > 1, no per-loop table
    del summary["objects"][9]["methods"]["texpose"]["per_loop"]
    assert "Per loop" not in bench.markdown(summary, ["texpose"])


def test_runs_table_pools_gains_over_runs(tmp_path, capsys, load_script):
    runs = load_script("benchmarks/selfsup_runs.py")

    def write(folder, seed, objs):
        d = tmp_path / folder / "cpu"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({"preset": "cpu", "seed": seed, "objects": {
            str(o): {"methods": {"syn": {"metrics": _m(a, 20.0, 1.0)}, "texpose": {"metrics": _m(b, 15.0, 1.0)}},
                     "training": {"texpose": {"pretrain": {"iterations": 1000 + seed, "crops_per_s": 50.0}}}}
            for o, (a, b) in objs.items()}}))

    write("duck_s0", 0, {9: (0.10, 0.25), 1: (0.20, 0.10)})
    write("duck_s1", 1, {9: (0.15, 0.20)})
    (tmp_path / "only_a").mkdir()  # (a) without (b) is left out
    (tmp_path / "only_a" / "summary.json").write_text(json.dumps(
        {"preset": "cpu", "seed": 2, "objects": {"9": {"methods": {"syn": {"metrics": _m(0.5, 1.0, 1.0)}}}}}))
    assert runs.main([str(tmp_path / "duck_s0"), str(tmp_path / "duck_s1" / "cpu" / "summary.json"),
                      str(tmp_path / "only_a")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "| 9 duck | 2 | 10.0 -> 25.0; 15.0 -> 20.0 | +15.0; +5.0 | 1000; 1001 | 12.5 | 22.5 | +10.0 |" in lines
    assert "| 1 ape | 1 | 20.0 -> 10.0 | -10.0 | 1000 | 20.0 | 10.0 | -10.0 |" in lines
    # pooled over 3 pairs: gains 15, 5, -10 -> mean 3.3, sd 12.6, se 7.3; mean of per-object means 0.0
    pooled = next(ln for ln in lines if ln.startswith("Over 3 (object, run) pairs"))
    assert "mean gain +3.3 points, standard error 7.3, range -10.0 to +15.0" in pooled
    assert "per-object means +0.0" in pooled
    assert [lab for lab, _ in runs.load_runs([str(tmp_path / "duck_s0")])] == ["duck_s0 (seed 0)"]
    # bad input names the file
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text("{not json")
    with pytest.raises(SystemExit, match="bad/summary.json: not valid JSON"):
        runs.main([str(tmp_path / "bad")])
    with pytest.raises(SystemExit, match="no summary.json"):
        runs.main([str(tmp_path / "missing")])


def test_train_stats_and_table(bench, tmp_path):
    out = tmp_path / "texpose"
    for stage, its in (("pretrain", 1518), ("loop1/finetune", 900)):
        (out / stage).mkdir(parents=True)
        rows = [{"iteration": i, "crops_per_s": c} for i, c in ((its // 2, 40.0), (its, 60.0), (its, 80.0))]
        (out / stage / "history.json").write_text(json.dumps(rows))
    stats = bench.train_stats(out)
    assert stats == {"pretrain": {"iterations": 1518, "crops_per_s": 60.0},
                     "loop1/finetune": {"iterations": 900, "crops_per_s": 60.0}}
    assert bench.train_stats(tmp_path / "nothing") == {}  # a method given the pretrained model: no history
    summary = {"preset": "cpu", "threads": 2, "objects": {1: {
        "train_images": 62, "test_images": 61, "timings": {}, "training": {"texpose": stats},
        "methods": {"syn": {"metrics": _m(0.1, 20.0, 1.0)}, "texpose": {"metrics": _m(0.2, 15.0, 1.0)}}}}}
    lines = bench.markdown(summary, ["texpose"]).splitlines()
    assert "| 1 | texpose | pretrain | 1518 | 60 |" in lines
    assert "| 1 | texpose | loop1/finetune | 900 | 60 |" in lines


def test_calibrated_columns_and_pooled_calibrated_gain(bench, tmp_path, capsys, load_script):
    """With depth_calibration the summary holds syn_cal / texpose_cal: extra columns, a second gain
    ((b) + cal against (a) as it is), and selfsup_runs.py --calibrated pools that gain."""
    methods = {"syn": {"metrics": _m(0.10, 20.0, 1.04)}, "texpose": {"metrics": _m(0.20, 15.0, 1.03)},
               "syn_cal": {"metrics": _m(0.08, 20.0, 1.01)}, "texpose_cal": {"metrics": _m(0.26, 15.0, 1.00)}}
    summary = {"preset": "cpu", "threads": 2, "seed": 1,
               "objects": {9: {"train_images": 62, "test_images": 61, "timings": {}, "methods": methods}}}
    lines = bench.markdown(summary, ["texpose"]).splitlines()
    hdr = next(ln for ln in lines if ln.startswith("| object | train/test |"))
    assert "| (a) syn-only | (b) TexPose | (a) syn-only + depth cal | (b) TexPose + depth cal | gain (b)-(a) | " \
           "gain (b) + cal - (a) | paper syn |" in hdr
    duck = next(ln for ln in lines if ln.startswith("| 9 duck | 62/61 |"))
    assert "| 10.0 | 20.0 | 8.0 | 26.0 | 10.0 | 16.0 | 15.0 | 55.5 | +40.5 |" in duck
    runs = load_script("benchmarks/selfsup_runs.py")
    (tmp_path / "r" / "cpu").mkdir(parents=True)
    (tmp_path / "r" / "cpu" / "summary.json").write_text(json.dumps(summary))
    assert runs.main([str(tmp_path / "r"), "--calibrated"]) == 0
    out = capsys.readouterr().out
    assert "(a) synthetic-only -> (b) TexPose + depth calibration" in out and "| 9 duck | 1 | 10.0 -> 26.0 | +16.0 |" in out
    assert runs.main([str(tmp_path / "r")]) == 0
    assert "| 9 duck | 1 | 10.0 -> 20.0 | +10.0 |" in capsys.readouterr().out


def test_error_sources_tells_a_depth_error_from_a_rotation_error(tmp_path, capsys, load_script):
    """benchmarks/error_sources.py on a hand-made run: (a) the GT poses 5 % too far, (b) the GT poses
    turned by 30 deg. GT depth fixes (a) only, GT rotation (b) only, GT translation (a) only."""
    from scipy.spatial.transform import Rotation

    from texpose.data.bop import BopDataset
    from texpose.data.results import PoseEstimate, write_results

    lmo = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "lmo"
    scene = BopDataset(lmo).scene(2, "test")
    ims = [39, 41, 58, 61]
    run = tmp_path / "run"
    run.mkdir()
    (run / "run_info_selfsup.json").write_text(json.dumps({"config": {
        "dataset": str(lmo), "scene_id": 2, "obj_ids": [9], "test_images": ims, "split": "test"}}))
    far, turned = [], []
    for im in ims:
        T = next(g for g in scene.gt[im] if g.obj_id == 9).T_m2c
        Tf, Tr = T.copy(), T.copy()
        Tf[:3, 3] *= 1.05
        Tr[:3, :3] = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ T[:3, :3]
        far.append(PoseEstimate(2, im, 9, 1.0, Tf))
        turned.append(PoseEstimate(2, im, 9, 1.0, Tr))
    write_results(run / "results_syn.csv", far)
    write_results(run / "results_selfsup.csv", turned)
    src = load_script("benchmarks/error_sources.py")
    rows = {r["method"]: r for r in src.run_rows(run)}
    assert set(rows) == {"(a)", "(b)"}
    a, b = rows["(a)"], rows["(b)"]
    assert (a["as is"], a["GT rotation"], a["GT depth"], a["GT translation"]) == (0.0, 0.0, 1.0, 1.0)
    assert (b["as is"], b["GT rotation"], b["GT depth"], b["GT translation"]) == (0.0, 1.0, 0.0, 0.0)
    assert a["median |log z ratio|"] == pytest.approx(np.log(1.05)) and b["median |log z ratio|"] < 1e-9
    assert src.main([str(tmp_path), "--plot", str(tmp_path / "bars.png")]) == 0
    assert "| mean of 1 | | (a) | 0.0 | 0.0 | 100.0 | 100.0 | 4.9 % |" in capsys.readouterr().out
    assert (tmp_path / "bars.png").stat().st_size > 1000
    with pytest.raises(SystemExit, match="no selfsup run"):
        src.find_runs(str(tmp_path / "nothing"))


def test_pose_dataset_tables_and_gpu_check_without_cuda(load_script, tmp_path, monkeypatch):
    """benchmarks/pose_dataset.py: its markdown table and target line from hand-made metrics, and
    --preset gpu on a machine without CUDA stops before any work with the reason."""
    import torch

    from texpose.runinfo import DeviceError

    pd = load_script("benchmarks/pose_dataset.py")
    per = {"5": {"add_s_recall": 0.02, "proj2d_recall": 0.1, "cm5deg5_recall": 0.0, "median_re_deg": 100.0,
                 "median_depth_error": 0.2, "n": 10},
           "9": {"add_s_recall": 0.30, "proj2d_recall": 0.5, "cm5deg5_recall": 0.1, "median_re_deg": 15.0,
                 "median_depth_error": 0.02, "n": 20}}
    md = pd.markdown(per, "t")
    assert "| can (5) | 2.0 | 10.0 | 0.0 | 100.0 | 20.0 | 10 |" in md
    assert "| **mean of 2** | 16.0 | 30.0 | 5.0 | 57.5 | 11.0 | 30 |" in md
    line = pd.targets(per)
    assert "mean ADD(-S) 16.0 % >= 25 %: NOT met" in line and "lowest 2.0" in line and "11.0 % <= 2.5 %: NOT met" in line
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match="sees no CUDA device"):
        pd.main(["--preset", "gpu", "--obj-ids", "9", "--out", str(tmp_path)])
    assert not any(tmp_path.rglob("*.npz"))


def test_pose_search_benchmark_sets_and_errors(load_script):
    ps = load_script("benchmarks/pose_search.py")
    cfg = ps.parse_sets(["candidates=50", "reach_deg=30", "depth_steps=0.95,1.05"])
    assert cfg.enabled and cfg.candidates == 50 and cfg.reach_deg == 30.0 and cfg.depth_steps == (0.95, 1.05)
    with pytest.raises(SystemExit, match="unknown key"):
        ps.parse_sets(["reach=30"])
    from texpose.geometry.rotations import axis_angle_to_matrix

    G = np.eye(4)
    G[:3, 3] = [0.0, 0.0, 800.0]
    T = G.copy()
    T[:3, :3] = axis_angle_to_matrix(np.radians([0.0, 0.0, 12.0]))
    T[:3, 3] += [3.0, 4.0, 0.0]
    e = ps.errors([T, G], [G, G])
    assert np.allclose(e, [[12.0, 5.0], [0.0, 0.0]], atol=1e-6)
    assert "within 10 deg  50.0 %" in ps.row("x", e, float(np.median(e[:, 0])))


def test_texture_table_and_scores(bench, tmp_path, lmo_root):
    """The texture row of the markdown, and texture_scores on LM-O photos: the CAD colours score above a copy of
    the duck in one flat colour, and the same model under two names scores the same."""
    import trimesh

    from texpose.data.bop import BopDataset

    summary = {"preset": "cpu", "threads": 2, "objects": {9: {
        "train_images": 30, "test_images": 31, "timings": {}, "texture_psnr_db": {"cad": 12.5, "texpose": 14.25},
        "methods": {"syn": {"metrics": _m(0.1, 20.0, 1.0)}, "texpose": {"metrics": _m(0.2, 15.0, 1.0)}}}}}
    md = bench.markdown(summary, ["texpose"])
    assert "| 9 duck | 12.50 | 14.25 | - |" in md.splitlines()
    ds = BopDataset(lmo_root)
    tm = trimesh.load(lmo_root / "models" / "obj_000009.ply", process=False)
    grey = tmp_path / "grey.ply"
    trimesh.Trimesh(tm.vertices, tm.faces, process=False,
                    vertex_colors=np.tile([90, 90, 90, 255], (len(tm.vertices), 1)).astype(np.uint8)).export(grey)
    _, test = bench.split_images(ds, 2, 9)
    cad = str(lmo_root / "models" / "obj_000009.ply")
    s = bench.texture_scores(ds, 2, 9, test[:3], {"cad": cad, "again": cad, "grey": str(grey)})
    assert s["cad"] == s["again"] and s["cad"] > s["grey"] + 1.0 and 5.0 < s["grey"] < s["cad"] < 30.0, s


def test_pose_search_benchmark_reads_a_loops_own_labels(load_script, tmp_path, lmo_root):
    """--run on a loop's OUT (benchmarks/selfsup.py's): its labels, and the dataset and scene of its run_info."""
    ps = load_script("benchmarks/pose_search.py")
    run = tmp_path / "obj_000009" / "texpose"
    (run / "loop1" / "labels").mkdir(parents=True)
    (run / "run_info_selfsup.json").write_text(json.dumps({"config": {"dataset": str(lmo_root), "scene_id": 2,
                                                                       "split": "test"}}))
    labels, ds, scene = ps.run_labels(run)
    assert labels == run / "loop1" / "labels" and ds.root == lmo_root and 9 in {g.obj_id for g in scene.gt[3]}
    with pytest.raises(SystemExit, match="no labels"):
        ps.run_labels(tmp_path / "empty")
