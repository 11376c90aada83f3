"""The markdown tables of benchmarks/selfsup.py, from a hand-made summary (no run)."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "selfsup.py"
    spec = importlib.util.spec_from_file_location("bench_selfsup", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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
