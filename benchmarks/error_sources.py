"""What limits ADD(-S) in finished self-supervision runs: rotation, or depth?

    python benchmarks/error_sources.py runs/s13/duck_s1 runs/s13/hp_s1_p25 [...] [--plot PNG]

Each argument is a `texpose selfsup` OUT folder, or a benchmarks/selfsup.py OUT folder holding
one (OUT/PRESET/obj_KKKKKK/texpose). For (a) results_syn.csv and (b) results_selfsup.csv (and
their *_calibrated.csv where the run has them) on the run's test images, ADD(-S) recall as it is,
then with one part of each estimate replaced by the ground truth (a diagnosis, not a method):

- GT rotation: the estimate's translation, the true rotation;
- GT depth: the estimate moved along its own ray to the true depth (rotation and projected
  centre its own);
- GT translation: the estimate's rotation, the true translation;

and the median |log(z_pred / z_gt)|, the per-image depth error. When "GT depth" lifts ADD(-S)
far more than "GT rotation", the depth of each image, not the rotation, holds the recall back.
``--plot``: the means per method as grouped bars (PNG).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def find_runs(arg: str) -> list[Path]:
    """Folders with run_info_selfsup.json at or below ``arg`` (up to three levels)."""
    p = Path(arg)
    found = [p] if (p / "run_info_selfsup.json").is_file() else []
    for pattern in ("*/run_info_selfsup.json", "*/*/run_info_selfsup.json", "*/*/*/run_info_selfsup.json"):
        found += [f.parent for f in sorted(p.glob(pattern))]
    if not found:
        raise SystemExit(f"{p}: no selfsup run here (run_info_selfsup.json) or up to three levels down")
    return found


def swap(T: np.ndarray, T_gt: np.ndarray, part: str) -> np.ndarray:
    """Estimate (4, 4) with its rotation, depth (along its ray) or translation from T_gt."""
    T = T.copy()
    if part == "rotation":
        T[:3, :3] = T_gt[:3, :3]
    elif part == "depth":
        T[:3, 3] *= T_gt[2, 3] / T[2, 3]
    elif part == "translation":
        T[:3, 3] = T_gt[:3, 3]
    else:
        raise ValueError(part)
    return T


def run_rows(run: Path) -> list[dict]:
    from texpose.data.bop import BopDataset
    from texpose.data.results import read_results
    from texpose.eval.evaluate import EvalConfig, evaluate

    info = json.loads((run / "run_info_selfsup.json").read_text())["config"]
    ds = BopDataset(info["dataset"])
    scene = ds.scene(info["scene_id"], info.get("split", "test"))
    rows = []
    for tag, name in (("(a)", "results_syn"), ("(b)", "results_selfsup"), ("(a) + cal", "results_syn_calibrated"),
                      ("(b) + cal", "results_selfsup_calibrated")):
        path = run / f"{name}.csv"
        if not path.is_file():
            continue
        ests = read_results(path)
        for oid in info["obj_ids"]:
            cfg = EvalConfig(split=info.get("split", "test"), scene_ids=[info["scene_id"]],
                             im_ids=info["test_images"], obj_ids=[oid])
            mine = [e for e in ests if e.obj_id == oid]
            rep = evaluate(ds, mine, cfg)
            # the GT instance each estimate was matched to (one instance per image and object in LM-O)
            gt = {(r.im_id, r.obj_id): scene.gt[r.im_id][r.gt_idx].T_m2c for r in rep.instances if r.found}
            matched = [e for e in mine if (e.im_id, oid) in gt]
            row = {"run": str(run), "obj_id": oid, "method": tag, "n": rep.per_object[oid]["n"],
                   "as is": rep.per_object[oid]["add_s_recall"]}
            for part in ("rotation", "depth", "translation"):
                swapped = [replace(e, T_m2c=swap(e.T_m2c, gt[(e.im_id, oid)], part)) for e in matched]
                row[f"GT {part}"] = evaluate(ds, swapped, cfg).per_object[oid]["add_s_recall"]
            z = np.array([e.T_m2c[2, 3] / gt[(e.im_id, oid)][2, 3] for e in matched])
            row["median |log z ratio|"] = float(np.median(np.abs(np.log(z)))) if len(z) else float("nan")
            rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    cols = ["as is", "GT rotation", "GT depth", "GT translation"]
    lines = ["**ADD(-S) recall %, with one part of each estimate from the ground truth**", "",
             "| run | object | method | " + " | ".join(cols) + " | median depth error |", "|" + "---|" * 8]
    for r in rows:
        lines.append(f"| {r['run']} | {r['obj_id']} | {r['method']} | "
                     + " | ".join(f"{100 * r[c]:.1f}" for c in cols)
                     + f" | {100 * r['median |log z ratio|']:.1f} % |")
    for m in dict.fromkeys(r["method"] for r in rows):
        sel = [r for r in rows if r["method"] == m]
        lines.append(f"| mean of {len(sel)} | | {m} | "
                     + " | ".join(f"{100 * np.mean([r[c] for r in sel]):.1f}" for c in cols)
                     + f" | {100 * np.mean([r['median |log z ratio|'] for r in sel]):.1f} % |")
    return "\n".join(lines)


def plot(rows: list[dict], path: str, methods: tuple[str, ...] = ("(a)", "(b)")) -> None:
    """Mean recall per method (groups: as is, GT rotation, GT depth, GT translation) as bars;
    the calibrated rows only move along the rays, which the GT depth column undoes, so they are left out."""
    from texpose.data.io import atomic_path
    from texpose.eval.plots import _plt

    cols = ["as is", "GT rotation", "GT depth", "GT translation"]
    methods = [m for m in dict.fromkeys(r["method"] for r in rows) if m in methods]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.4), dpi=110)
    w = 0.8 / len(methods)
    for i, m in enumerate(methods):
        sel = [r for r in rows if r["method"] == m]
        ax.bar(np.arange(len(cols)) + (i - (len(methods) - 1) / 2) * w,
               [100 * np.mean([r[c] for r in sel]) for c in cols], w,
               label=f"{ {'(a)': '(a) synthetic-only', '(b)': '(b) TexPose'}.get(m, m)} (mean of {len(sel)})")
    ax.set_xticks(np.arange(len(cols)), ["as is", "GT rotation", "GT depth\n(along own ray)", "GT translation"])
    ax.set_ylabel("ADD(-S) recall @0.1d, %")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="selfsup OUT folders (or folders above them)")
    ap.add_argument("--plot", metavar="PNG", help="also draw the means per method as bars")
    args = ap.parse_args(argv)
    rows = [r for a in args.runs for run in find_runs(a) for r in run_rows(run)]
    print(markdown(rows))
    if args.plot:
        plot(rows, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
