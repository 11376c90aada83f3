"""Issue 38's parts of the estimator: the translation fitted to a silhouette, the amodal mask head,
fresh crops streamed into the bank, the encoder's own learning rate, strong augmentation, and clear
errors for bad budgets and mismatched checkpoints."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from texpose.geometry.raycast import MeshRaycaster
from texpose.pose.config import AugmentConfig, PoseModelConfig, PoseTrainConfig, strong_augment
from texpose.pose.crops import input_and_output_crops
from texpose.pose.silhouette import fit_translation
from texpose.pose.synth import box_down, projected_bbox, sample_pose, supersample_K, synth_bank

from .conftest import TINY_K, tiny_synth_config


def _posed(mesh, seed=0):
    return sample_pose(np.random.default_rng(seed), tiny_synth_config())


def test_silhouette_fit_recovers_depth_and_lateral_position(textured_mesh):
    """From the silhouette at the true pose (area-sampled, as the soft mask of a good network), a
    translation 5 % too deep and 4 mm off comes back to within 0.3 % of depth and 0.5 mm laterally."""
    caster = MeshRaycaster(textured_mesh)
    T = _posed(textured_mesh)
    _, c_out = input_and_output_crops(projected_bbox(textured_mesh, T, TINY_K), 64)
    K = c_out.K(TINY_K)
    prob = box_down(caster.silhouette(T, supersample_K(K, 8), 32 * 8, 32 * 8).astype(float), 8)
    T0 = T.copy()
    T0[:3, 3] = T[:3, 3] * 1.05 + np.array([4.0, -2.0, 0.0])
    fit = fit_translation(caster, T0, K, prob)
    assert abs(fit[2, 3] / T[2, 3] - 1) < 0.003
    assert np.abs(fit[:2, 3] - T[:2, 3]).max() < 0.5
    assert np.array_equal(fit[:3, :3], T0[:3, :3])  # the rotation stays
    # nothing to fit to: unchanged; a fit that would move depth by > 30 %: unchanged
    assert np.array_equal(fit_translation(caster, T0, K, np.zeros_like(prob)), T0)
    assert np.array_equal(fit_translation(caster, T0, K, np.ones_like(prob)), T0)


def test_silhouette_is_the_hit_mask_of_render(textured_mesh):
    caster = MeshRaycaster(textured_mesh)
    T = _posed(textured_mesh, 3)
    assert np.array_equal(caster.silhouette(T, TINY_K, 120, 160), caster.render(T, TINY_K, 120, 160, False).hit)


def test_amodal_head_and_its_loss():
    from texpose.pose.model import PoseNet
    from texpose.pose.train import pose_losses, select_objects

    cfg = PoseModelConfig(input_size=32, num_objects=2, amodal_mask=True)
    net = PoseNet(cfg)
    out = net(torch.rand(3, 3, 32, 32), torch.tensor([0, 1, 1]))
    assert out["amodal_logits"].shape == (3, 1, 16, 16) and out["xyz"].shape == (3, 3, 16, 16)
    m = torch.zeros(3, 1, 16, 16)
    batch = {"mask_visib": m, "mask": m + 1, "xyz": torch.zeros(3, 3, 16, 16)}
    terms = pose_losses(out, batch, PoseTrainConfig(model=cfg))
    assert "amodal" in terms and terms["amodal"] > 0
    ck = {"model": net.state_dict(), "model_config": {"amodal_mask": True, "num_objects": 2}, "obj_ids": [4, 7],
          "objects": [{"obj_id": 4}, {"obj_id": 7}]}
    sub = select_objects(ck, [7])
    assert sub["model"]["head.weight"].shape[0] == 5
    assert torch.equal(sub["model"]["head.weight"], net.state_dict()["head.weight"][5:10])


def test_crop_stream_replaces_the_oldest_crops_with_those_synth_bank_would_draw(textured_mesh):
    """Streamed crop k of an object is crop k of a larger synth_bank (its own generator), written over
    the object's rows in order."""
    import time

    from texpose.pose.synth import CropStream

    cfg = tiny_synth_config()
    n = 4
    bank = synth_bank([textured_mesh], [None], n, 32, 5, cfg, progress=False)
    bigger = synth_bank([textured_mesh], [None], n + 3, 32, 5, cfg, progress=False)
    stream = CropStream([textured_mesh], [None], n, 32, 5, cfg, workers=1)
    try:
        got, t0 = 0, time.monotonic()
        while got < 3 and time.monotonic() - t0 < 60:
            got += stream.refresh(bank, max_crops=3 - got)
            time.sleep(0.05)
    finally:
        stream.close()
    assert got == 3
    assert np.array_equal(bank.rgb[:3], bigger.rgb[n:n + 3]) and np.array_equal(bank.xyz[3], bigger.xyz[3])


def test_encoder_learning_rate_and_frozen_encoder(tmp_path, textured_mesh):
    from texpose.pose.objects import ObjectModel
    from texpose.pose.synth import synth_crops
    from texpose.pose.train import PoseTrainer

    bank = synth_crops(textured_mesh, 8, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    obj = ObjectModel.from_mesh(1, textured_mesh)
    cfg = PoseTrainConfig(obj_ids=[1], model=PoseModelConfig(input_size=32), batch_size=4, iterations=2,
                          threads=1, lr=1e-3, encoder_lr=1e-4)
    tr = PoseTrainer(cfg, [obj], bank, tmp_path / "a", progress=False)
    assert cfg.model.num_objects == 1 and tr.cfg is not cfg  # the caller's config is not written to
    tr.step()
    lrs = [g["lr"] for g in tr.opt.param_groups]
    assert np.isclose(lrs[0], 1e-4) and np.isclose(lrs[1], 1e-3)
    frozen = PoseTrainer(replace(cfg, freeze_encoder=True), [obj], bank, tmp_path / "b", progress=False)
    before = [q.clone() for q in frozen.model.encoder.parameters()]
    frozen.step()
    assert all(torch.equal(a, b) for a, b in zip(before, frozen.model.encoder.parameters()))


def test_strong_augmentation_is_deterministic_and_drops_cells():
    from texpose.pose.augment import Augmenter, coarse_dropout

    aug = Augmenter(strong_augment(backgrounds="procedural"))
    x = torch.rand(6, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    fg = torch.zeros(6, 32, 32)
    fg[:, 8:24, 8:24] = 0.7
    a = aug(x, fg, torch.Generator().manual_seed(1))
    assert torch.equal(a, aug(x, fg, torch.Generator().manual_seed(1))) and a.min() >= 0 and a.max() <= 1
    d = coarse_dropout(torch.ones(2, 3, 26, 26), torch.tensor([True, False]), 0.5, 1 / 13,
                       torch.Generator().manual_seed(0))
    assert 0.3 < (d[0] == 0).float().mean() < 0.7 and torch.equal(d[1], torch.ones(3, 26, 26))


def test_hdri_backgrounds_are_photos():
    pytest.importorskip("bpy")
    from texpose.pose.augment import Augmenter

    aug = Augmenter(AugmentConfig(backgrounds="hdri"))
    bg = aug.background(4, 32, torch.Generator().manual_seed(0))
    assert bg.shape == (4, 3, 32, 32) and 0.05 < bg.mean() < 0.95 and bg.std() > 0.02


@pytest.mark.parametrize("value", ["0", "nan", "-3", "inf"])
def test_train_pose_rejects_a_budget_that_cannot_end(value, tiny_bop, tmp_path, capsys):
    from texpose.cli import main

    with pytest.raises(SystemExit) as e:
        main(["train-pose", "--augment", "mild", "--dataset", str(tiny_bop), "--obj-ids", "1", "--out", str(tmp_path / "o"),
              "--minutes", value])
    assert e.value.code == 2 and "--minutes" in capsys.readouterr().err
    with pytest.raises(ValueError, match="minutes"):
        PoseTrainConfig(minutes=float(value))


def test_a_checkpoint_whose_weights_do_not_match_its_config_names_the_file(trained, tmp_path):
    from texpose.data.io import DataError
    from texpose.pose.predict import PosePredictor

    _, ck_path, _, _ = trained
    ck = torch.load(ck_path, weights_only=False)
    ck["model_config"] = {**ck["model_config"], "decoder_width": 48}
    bad = tmp_path / "bad.pt"
    torch.save(ck, bad)
    with pytest.raises(DataError, match=r"bad\.pt: its weights do not match its model_config: size mismatch"):
        PosePredictor(bad)
