"""The markdown tables of benchmarks/selfsup.py and selfsup_runs.py, from hand-made summaries (no run)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest


def _load(name: str):
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bench():
    return _load("selfsup")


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


def test_runs_table_pools_gains_over_runs(tmp_path, capsys):
    runs = _load("selfsup_runs")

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
