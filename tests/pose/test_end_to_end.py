"""End to end: train a tiny model on ray-cast crops of a generated textured object for
300 iterations (~40 s on one core; an iteration budget keeps the test deterministic on a busy machine), predict on a tiny BOP scene from jittered GT boxes, evaluate with
texpose.eval, and beat a trivial baseline (a fixed rotation, translation from the box)."""
import json

import numpy as np

from texpose.data.bop import BopDataset
from texpose.data.io import read_mask
from texpose.data.results import PoseEstimate, read_results
from texpose.eval.evaluate import EvalConfig, evaluate
from texpose.geometry.conventions import make_T
from texpose.pose.config import PoseModelConfig, PoseTrainConfig
from texpose.pose.objects import ObjectModel
from texpose.pose.predict import gt_detections, predict_dataset, read_mask_index
from texpose.pose.synth import synth_crops, upper_view_rotation
from texpose.pose.train import PoseTrainer, load_checkpoint

from .conftest import tiny_synth_config


def box_baseline(ds, scene, dets, diameter):
    """Trivial estimator: one fixed rotation; translation along the box centre's ray at the
    depth where the diameter spans the box."""
    R = upper_view_rotation(np.random.default_rng(0), (45.0, 45.0), 0.0)
    out = []
    for d in dets:
        K = scene.camera(d.im_id).cam_K
        x, y, w, h = d.bbox
        z = K[0, 0] * diameter / max(w, h)
        c = np.array([x + (w - 1) / 2, y + (h - 1) / 2])
        t = z * np.array([(c[0] - K[0, 2]) / K[0, 0], (c[1] - K[1, 2]) / K[1, 1], 1.0])
        out.append(PoseEstimate(d.scene_id, d.im_id, d.obj_id, 1.0, make_T(R, t)))
    return out


def test_training_writes_checkpoint_curve_and_run_info(trained):
    tr, ck_path, _, _ = trained
    ck = load_checkpoint(ck_path)
    assert ck["obj_ids"] == [1] and ck["iteration"] == tr.iteration == 300
    assert (ck_path.parent / "loss_curve.png").stat().st_size > 1000
    info = json.loads((ck_path.parent / "run_info_train_pose.json").read_text())
    assert info["seed"] == 0 and info["config"]["lr"] == 1e-3
    h = tr.history
    assert h[-1]["xyz"] < 0.6 * h[0]["xyz"] and h[-1]["mask"] < 0.6 * h[0]["mask"]
    assert h[-1]["lr"] < 0.01 * tr.cfg.lr  # the anneal ended at the budget


def test_predict_and_evaluate_beat_a_trivial_baseline(trained, tmp_path):
    _, ck, ds, mesh = trained
    res = predict_dataset(ck, ds, [0], tmp_path, progress=False)
    ests = read_results(res)
    rep = evaluate(ds, ests, EvalConfig(obj_ids=[1])).per_object[1]
    scene = ds.scene(0)
    dets = gt_detections(scene, [1], seed=0)
    base = evaluate(ds, box_baseline(ds, scene, dets, ds.models_info[1].diameter), EvalConfig(obj_ids=[1]))
    base = base.per_object[1]
    assert rep["n"] == 16 and rep["n_found"] >= 14
    assert rep["mean_re_deg"] < 0.6 * base["mean_re_deg"], (rep, base)
    assert rep["proj2d_recall"] > base["proj2d_recall"] + 0.25, (rep, base)
    # predicted visible masks: full-size PNGs in mask_visib layout with an index
    idx = read_mask_index(tmp_path / "000000" / "mask_visib_index.json")
    assert len(idx) == 16
    ious = []
    for (im, oid), files in idx.items():
        m = read_mask(files[0])
        assert m.shape == (120, 160) and files[0].name == f"{im:06d}_000000.png"
        gt = scene.mask(im, 0)
        ious.append((m & gt).sum() / max((m | gt).sum(), 1))
    assert np.mean(ious) > 0.5


def test_gt_boxes_are_fixed_by_seed(tiny_bop):
    scene = BopDataset(tiny_bop).scene(0)
    a = gt_detections(scene, [1], seed=3)
    b = gt_detections(scene, [1], seed=3)
    c = gt_detections(scene, [1], seed=4)
    assert [d.bbox for d in a] == [d.bbox for d in b] != [d.bbox for d in c]
    # a subset of images gets the same boxes as the full set (seeded per instance)
    sub = gt_detections(scene, [1], im_ids=[3, 5], seed=3)
    assert [d.bbox for d in sub] == [d.bbox for d in a if d.im_id in (3, 5)]
    assert gt_detections(scene, [2], seed=3) == []


def test_resume_continues_from_the_checkpoint(textured_mesh, tmp_path):
    bank = synth_crops(textured_mesh, 8, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    obj = ObjectModel.from_mesh(1, textured_mesh)
    cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), batch_size=4, iterations=3,
                          threads=1, log_every=1)
    PoseTrainer(cfg, [obj], bank, tmp_path, progress=False).train()
    cfg.iterations = 5
    tr = PoseTrainer(cfg, [obj], bank, tmp_path, progress=False)
    assert tr.iteration == 3
    tr.train()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["iteration"] == 5
    assert [h["iteration"] for h in tr.history] == [1, 2, 3, 4, 5]
    fresh = PoseTrainer(cfg, [obj], bank, tmp_path, resume=False, progress=False)
    assert fresh.iteration == 0


def test_time_budget_stops_and_anneals(textured_mesh, tmp_path):
    bank = synth_crops(textured_mesh, 8, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), batch_size=4, minutes=0.04,
                          threads=1, log_every=1)
    tr = PoseTrainer(cfg, [ObjectModel.from_mesh(1, textured_mesh)], bank, tmp_path, progress=False)
    tr.train()
    assert 2.4 <= tr.elapsed < 2.4 + 5.0
    lrs = [h["lr"] for h in tr.history]
    assert lrs[0] == cfg.lr and lrs[-1] < 0.3 * cfg.lr


def test_weight_init_follows_the_seed(textured_mesh, tmp_path):
    """Two trainers with one seed start from the same weights (and the global RNG is left alone);
    another seed starts elsewhere."""
    import torch

    bank = synth_crops(textured_mesh, 4, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    obj = ObjectModel.from_mesh(1, textured_mesh)

    def weights(seed: int, d: str):
        cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), iterations=1, seed=seed, threads=1)
        return PoseTrainer(cfg, [obj], bank, tmp_path / d, resume=False, progress=False).model.state_dict()

    state = torch.random.get_rng_state()
    a, b, c = weights(3, "a"), weights(3, "b"), weights(4, "c")
    assert torch.equal(torch.random.get_rng_state(), state)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_bf16_autocast_trains_in_bf16_with_fp32_losses(textured_mesh, tmp_path):
    """bf16: the forward pass runs in bf16 (its outputs, before the fp32 losses, are bf16), the step's losses
    stay close to fp32's from the same weights and batch, and run_info records the setting."""
    import json

    import torch

    bank = synth_crops(textured_mesh, 8, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    obj = ObjectModel.from_mesh(1, textured_mesh)
    dtypes, losses = {}, {}
    for flag in (False, True):
        cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32, patch_pnp=True, amodal_mask=True),
                              batch_size=4, iterations=1, threads=1, bf16=flag)
        tr = PoseTrainer(cfg, [obj], bank, tmp_path / str(flag), resume=False, progress=False)
        hook = tr.model.register_forward_hook(lambda m, i, o, f=flag: dtypes.__setitem__(f, o["xyz"].dtype))
        losses[flag] = tr.step()
        hook.remove()
        tr.train()
        assert json.loads((tmp_path / str(flag) / "run_info_train_pose.json").read_text())["bf16"] is flag
    assert dtypes == {False: torch.float32, True: torch.bfloat16}
    for k in ("mask", "xyz", "rot", "site"):
        assert abs(losses[True][k] - losses[False][k]) <= 0.05 * abs(losses[False][k]) + 1e-3, (k, losses)
