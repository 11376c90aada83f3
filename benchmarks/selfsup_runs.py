"""Several runs of benchmarks/selfsup.py (seeds, reruns) in one table: how large is the gain, and how sure?

    python benchmarks/selfsup_runs.py runs/s11/duck_s1 runs/s11/ape_s1 runs/bench_selfsup [--metric add_s_recall]
                                      [--calibrated]

Each argument is a summary.json or a folder holding one (OUT or OUT/PRESET). Per object, one
column per run: (a) synthetic-only -> (b) TexPose and the gain (b) - (a); then the mean gain
per object and over every (object, run) pair, with its standard error and its range. Runs of
one object differ by seed and by the machine's speed (pretraining and fine-tuning are
time-boxed), so one run per object says little when the spread is as large as the gain.
``--calibrated``: (b) with its label-free depth factor (config depth_calibration), against (a) as it is.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from selfsup import CAL, NAMES, _metric  # noqa: E402  (the benchmark's object names and metric lookup)


def find_summary(arg: str) -> Path:
    """summary.json itself, or the one summary.json under a benchmark's OUT folder."""
    p = Path(arg)
    if p.is_file():
        return p
    found = sorted(p.glob("summary.json")) + sorted(p.glob("*/summary.json"))
    if not found:
        raise SystemExit(f"{p}: no summary.json here or one level down (run benchmarks/selfsup.py --out {p})")
    if len(found) > 1:
        raise SystemExit(f"{p}: several summary.json ({', '.join(map(str, found))}); name one")
    return found[0]


def load_runs(args: list[str]) -> list[tuple[str, dict]]:
    """(label, summary) per run; the label is the run's folder and seed."""
    runs = []
    for a in args:
        path = find_summary(a)
        try:
            s = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise SystemExit(f"{path}: not valid JSON ({e})")
        if not isinstance(s.get("objects"), dict):
            raise SystemExit(f"{path}: no 'objects' (not a benchmarks/selfsup.py summary)")
        d = path.parent.parent if path.parent.name == s.get("preset") else path.parent
        runs.append((f"{d.name} (seed {s.get('seed', '?')})", s))
    return runs


def gains(runs: list[tuple[str, dict]], metric: str = "add_s_recall", b_method: str = "texpose") -> dict[int, list[dict]]:
    """{obj_id: [{"run", "a", "b", "pretrain_its"}, ...]} over the runs that have both (a) and (b)
    (``b_method``: texpose, or texpose_cal for the calibrated one) of the object; pretrain_its is
    None in summaries written before it was recorded."""
    out: dict[int, list] = {}
    for label, s in runs:
        for oid, rec in s["objects"].items():
            a, b = _metric(rec, "syn", metric), _metric(rec, b_method, metric)
            its = rec.get("training", {}).get("texpose", {}).get("pretrain", {}).get("iterations")
            if a is not None and b is not None:
                out.setdefault(int(oid), []).append({"run": label, "a": float(a), "b": float(b), "pretrain_its": its})
    return dict(sorted(out.items()))


def markdown(per_obj: dict[int, list[dict]], metric: str = "add_s_recall", b_label: str = "(b) TexPose") -> str:
    """Per object: every run's (a) -> (b) and the mean gain; then the pooled mean gain ± its standard error."""
    lines = [f"**{metric}, %: (a) synthetic-only -> {b_label}, per run**", "",
             "| object | runs | (a) -> (b) per run | gain per run | pretraining its. | mean (a) | mean (b) | mean gain |",
             "|---|---|---|---|---|---|---|---|"]
    pooled, obj_means = [], []
    for oid, rows in per_obj.items():
        a = np.array([r["a"] for r in rows]) * 100
        b = np.array([r["b"] for r in rows]) * 100
        pooled += list(b - a)
        obj_means.append((b - a).mean())
        lines.append(f"| {oid} {NAMES.get(oid, '')} | {len(rows)} | "
                     + "; ".join(f"{x:.1f} -> {y:.1f}" for x, y in zip(a, b)) + " | "
                     + "; ".join(f"{g:+.1f}" for g in b - a) + " | "
                     + "; ".join("-" if r["pretrain_its"] is None else str(r["pretrain_its"]) for r in rows)
                     + f" | {a.mean():.1f} | {b.mean():.1f} | {(b - a).mean():+.1f} |")
    if pooled:
        g = np.array(pooled)
        se = g.std(ddof=1) / np.sqrt(len(g)) if len(g) > 1 else float("nan")
        lines += ["", f"Over {len(g)} (object, run) pairs: mean gain {g.mean():+.1f} points, standard error "
                      f"{se:.1f}, range {g.min():+.1f} to {g.max():+.1f}; mean of the {len(obj_means)} "
                      f"per-object means {np.mean(obj_means):+.1f}. The paper's mean gain on LM-O is +13.8."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="summary.json files or benchmark OUT folders")
    ap.add_argument("--metric", default="add_s_recall", choices=["add_s_recall", "proj2d_recall", "cm5deg5_recall"])
    ap.add_argument("--calibrated", action="store_true", help="(b) with its label-free depth factor")
    args = ap.parse_args(argv)
    b = "texpose" + (CAL if args.calibrated else "")
    per_obj = gains(load_runs(args.runs), args.metric, b)
    if not per_obj:
        raise SystemExit(f"no object has both (a) and {b} in these runs")
    print(markdown(per_obj, args.metric, "(b) TexPose" + (" + depth calibration" if args.calibrated else "")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
