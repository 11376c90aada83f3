"""Evaluate pose estimates: :func:`evaluate_results`, what ``texpose eval`` runs and ``texpose.evaluate_results``
is (the Python API, :mod:`texpose.api`)."""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..data.bop import BopDataset
from ..data.io import write_json
from ..data.results import PoseEstimate
from .evaluate import EvalConfig, EvalReport


@dataclass
class EvalResult:
    """The scores of :func:`evaluate_results`.

    ``metrics``: the metrics document (what ``--out`` holds): ``per_object`` {obj_id (str): {n, n_found,
    add_s_recall, proj2d_recall, cm5deg5_recall (fractions 0..1), auc_add_s, mean_te_mm, mean_re_deg, ...}},
    ``mean`` (the same keys, over the objects), ``bop19`` (with ``config.bop19``: AR and its recalls),
    ``results_check`` (with ``config.bop19`` and a results file: would BOP accept it), ``config``, ``results``,
    ``dataset``, ``versions``. ``report``: the :class:`~texpose.eval.evaluate.EvalReport` (per-instance
    errors, recall curves); ``out`` / ``curves``: the files written, if any (absolute)."""

    report: EvalReport
    metrics: dict
    out: Path | None = None
    curves: Path | None = None

    @property
    def mean(self) -> dict:
        """The mean over the objects: ``{"add_s_recall": 0.25, ...}``."""
        return self.report.mean

    def table(self) -> str:
        """The metrics as the text table ``texpose eval`` prints."""
        return self.report.table()


def evaluate_results(dataset: str | os.PathLike, results: str | os.PathLike | Sequence[PoseEstimate],
                     config: EvalConfig | None = None, *, out: str | os.PathLike | None = None,
                     curves: str | os.PathLike | None = None) -> EvalResult:
    """ADD(-S), proj-2D, 5cm5deg and the AUC of ADD(-S) (with ``config.bop19``: BOP'19's VSD, MSSD, MSPD and AR)
    of pose estimates against a BOP dataset's ground truth.

    ``dataset``: the BOP root (models/ or models_eval/ with models_info.json, SPLIT/SCENE/scene_gt.json);
    ``results``: a BOP results CSV (scene_id, im_id, obj_id, score, R, t in mm, time) or a list of
    :class:`~texpose.data.results.PoseEstimate`; ``config``: which scenes, images and objects, the thresholds
    (default :class:`~texpose.eval.evaluate.EvalConfig`: every scene and object of the results). A GT instance
    without an estimate counts as a failure. ``out``: also write the metrics JSON there; ``curves``: a PNG of
    the ADD(-S) recall curves. Paths are relative to the current folder. Raises
    :class:`~texpose.data.io.DataError` when no estimate can be scored.
    """
    from ..data.results import check_bop19_results, read_results
    from ..runinfo import to_jsonable, versions
    from .evaluate import evaluate

    cfg = config or EvalConfig()
    ds = BopDataset(dataset)
    is_file = isinstance(results, (str, os.PathLike))
    ests = read_results(results) if is_file else list(results)
    source = str(results) if is_file else "estimates"
    rep = evaluate(ds, ests, cfg, source=source)  # a file where nothing can be scored fails here
    metrics = {**rep.to_json()}
    if cfg.bop19 and is_file:
        problems = check_bop19_results(results)
        metrics["results_check"] = {"bop19_accepted": not problems, "problems": problems}
    metrics.update({"config": to_jsonable(cfg), "results": source, "dataset": str(dataset), "versions": versions()})
    if out is not None:
        write_json(out, metrics)
    if curves is not None:
        from .plots import plot_recall_curves

        plot_recall_curves({f"obj {k}": v for k, v in rep.curves.items()}, curves)
    return EvalResult(rep, metrics, Path(out).absolute() if out is not None else None,
                      Path(curves).absolute() if curves is not None else None)
