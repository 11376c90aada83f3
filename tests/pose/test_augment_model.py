"""Augmentation determinism, network shapes, losses, schedule, one optimisation step."""
import numpy as np
import pytest
import torch

from texpose.geometry.conventions import make_T
from texpose.geometry.rotations import axis_angle_to_matrix, egocentric_to_allocentric, matrix_to_rot6d
from texpose.pose.augment import Augmenter, load_backgrounds
from texpose.pose.config import AugmentConfig, PoseModelConfig, PoseTrainConfig
from texpose.pose.model import PoseNet, count_parameters, decode_site, site_targets
from texpose.pose.train import batch_tensors, freeze_batchnorm, lr_factor, pose_losses
from texpose.pose.synth import synth_crops

from .conftest import tiny_synth_config


def _imgs(n=4, s=32):
    g = torch.Generator().manual_seed(0)
    img = torch.rand(n, 3, s, s, generator=g)
    fg = torch.zeros(n, s, s, dtype=torch.bool)
    fg[:, 8:24, 8:24] = True
    return img, fg


def test_augmentation_is_deterministic_by_seed():
    aug = Augmenter(AugmentConfig())
    img, fg = _imgs()
    a = aug(img, fg, torch.Generator().manual_seed(5))
    b = aug(img, fg, torch.Generator().manual_seed(5))
    c = aug(img, fg, torch.Generator().manual_seed(6))
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    assert a.shape == img.shape and a.min() >= 0 and a.max() <= 1
    # global RNG plays no part
    torch.manual_seed(0)
    d = aug(img, fg, torch.Generator().manual_seed(5))
    assert torch.equal(a, d)


def test_background_replacement_only_outside_the_foreground(tmp_path):
    import cv2

    cfg = AugmentConfig(brightness=0, contrast=0, saturation=0, hue=0, p_blur=0, noise_std=0)
    img, fg = _imgs()
    out = Augmenter(cfg)(img, fg, torch.Generator().manual_seed(1))
    m = fg.unsqueeze(1).expand_as(img)
    assert torch.allclose(out[m], img[m])
    assert (out[~m] - img[~m]).abs().mean() > 0.1
    # backgrounds from a folder
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"b{i}.png"), np.full((40, 50, 3), 40 + 100 * i, np.uint8))
    bgs = load_backgrounds(tmp_path, size=64)
    assert bgs.shape == (2, 3, 64, 64)
    out2 = Augmenter(AugmentConfig(**{**cfg.__dict__, "background_dir": str(tmp_path)}))(
        img, fg, torch.Generator().manual_seed(1))
    vals = set(np.round(out2[~m].numpy() * 255).astype(int).tolist())
    assert vals <= {40, 140}
    with pytest.raises(ValueError, match="background folder not found"):
        load_backgrounds(tmp_path / "nope")


def test_a_banks_uint8_coverage_composites_as_its_fraction():
    """A crop bank stores coverage as uint8 (255 = covered): it must act as coverage / 255, not as 0-255
    weights (a benchmark that passed the bank's array straight in scored garbage crops)."""
    cfg = AugmentConfig(brightness=0, contrast=0, saturation=0, hue=0, p_blur=0, noise_std=0)
    img, fg = _imgs()
    cov = fg.float()
    cov[:, 8, 8:24] = 0.5  # a soft edge
    as_u8 = (cov * 255).round().to(torch.uint8)
    a = Augmenter(cfg)(img, cov * 255 / 255, torch.Generator().manual_seed(3))
    b = Augmenter(cfg)(img, as_u8, torch.Generator().manual_seed(3))
    assert torch.allclose(a, b, atol=2e-3)
    assert b.min() >= 0 and b.max() <= 1


def test_colour_jitter_changes_the_object_too():
    img, fg = _imgs()
    out = Augmenter(AugmentConfig(p_background=0))(img, fg, torch.Generator().manual_seed(2))
    assert (out - img).abs().mean() > 0.01


@pytest.mark.parametrize("size,objects,head", [(64, 1, False), (32, 3, True), (128, 1, False)])
def test_network_shapes(size, objects, head):
    cfg = PoseModelConfig(input_size=size, num_objects=objects, patch_pnp=head)
    net = PoseNet(cfg).eval()
    x = torch.rand(2, 3, size, size)
    oi = torch.tensor([0, objects - 1])
    out = net(x, oi if objects > 1 else None)
    s = size // 2
    assert out["mask_logits"].shape == (2, 1, s, s) and out["xyz"].shape == (2, 3, s, s)
    assert out["xyz"].min() >= 0 and out["xyz"].max() <= 1
    assert ("site" in out) == head and ("rot6d_allo" in out) == head
    if head:
        assert out["site"].shape == (2, 3) and out["rot6d_allo"].shape == (2, 6)
    with pytest.raises(ValueError, match="expects"):
        net(torch.rand(1, 3, size + 32, size + 32))
    if objects > 1:
        with pytest.raises(ValueError, match="obj_index"):
            net(x)


def test_narrow_finest_decoder_level():
    """decoder_fine_width: the S/2 level (and the heads) at fewer channels; same outputs' shapes,
    fewer parameters; None keeps the former layout (its checkpoints load)."""
    wide = PoseNet(PoseModelConfig(input_size=128, patch_pnp=True))
    narrow = PoseNet(PoseModelConfig(input_size=128, patch_pnp=True, decoder_fine_width=16)).eval()
    assert narrow.lateral[0].out_channels == 16 and narrow.head.in_channels == 16 and wide.narrow is None
    assert count_parameters(narrow) < count_parameters(wide)
    out = narrow(torch.rand(2, 3, 128, 128))
    assert out["xyz"].shape == (2, 3, 64, 64) and out["site"].shape == (2, 3)
    assert not any(k.startswith("narrow.") for k in wide.state_dict())


def test_width_gives_about_three_million_parameters():
    n = count_parameters(PoseNet(PoseModelConfig()))
    assert 2.5e6 < n < 3.5e6


def test_per_object_heads_are_selected_by_index():
    net = PoseNet(PoseModelConfig(input_size=32, num_objects=2)).eval()
    x = torch.rand(1, 3, 32, 32)
    a = net(x, torch.tensor([0]))["xyz"]
    b = net(x, torch.tensor([1]))["xyz"]
    assert not torch.allclose(a, b)


def test_channels_last_computes_what_nchw_does_and_loads_its_weights():
    """The NHWC layout is a speed setting only: same outputs and gradients, and a state dict of one
    layout loads into the other (checkpoints of either kind stay usable)."""
    torch.manual_seed(0)
    nchw = PoseNet(PoseModelConfig(input_size=32, num_objects=2, patch_pnp=True, channels_last=False))
    nhwc = PoseNet(PoseModelConfig(input_size=32, num_objects=2, patch_pnp=True))
    nhwc.load_state_dict(nchw.state_dict())
    assert nhwc.encoder.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
    x, oi = torch.rand(3, 3, 32, 32), torch.tensor([0, 1, 1])
    a, b = nchw(x, oi), nhwc(x, oi)
    assert set(a) == set(b) == {"mask_logits", "xyz", "rot6d_allo", "site"}
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-4, rtol=1e-4)
    sum(v.square().sum() for v in a.values()).backward()
    sum(v.square().sum() for v in b.values()).backward()
    for p, q in zip(nchw.parameters(), nhwc.parameters()):  # float32 summation order differs: ~1e-3
        assert float((p.grad - q.grad).norm()) <= 1e-2 * float(p.grad.norm()) + 1e-6
    back = PoseNet(PoseModelConfig(input_size=32, num_objects=2, patch_pnp=True, channels_last=False))
    back.load_state_dict(nhwc.state_dict())
    torch.testing.assert_close(back(x, oi)["xyz"], b["xyz"], atol=1e-4, rtol=1e-4)


def test_site_roundtrip():
    rng = np.random.default_rng(0)
    T = np.stack([make_T(axis_angle_to_matrix(rng.normal(size=3)), np.array([30.0, -20, 600]) + rng.normal(size=3) * 20)
                  for _ in range(4)])
    K = torch.tensor([[[300.0, 0, 31.5], [0, 300, 31.5], [0, 0, 1]]]).repeat(4, 1, 1).double()
    Tt = torch.from_numpy(T)
    diag = torch.full((4,), 120.0, dtype=torch.float64)
    site = site_targets(Tt, K, 64, diag)
    R_allo = egocentric_to_allocentric(T[:, :3, :3], T[:, :3, 3])
    back = decode_site(matrix_to_rot6d(torch.from_numpy(R_allo)), site, K, 64, diag).numpy()
    assert np.abs(back - T).max() < 1e-6


def test_lr_schedule_flat_then_cosine_to_zero_at_budget():
    assert lr_factor(0.0, 0.5) == 1.0 and lr_factor(0.5, 0.5) == 1.0
    assert np.isclose(lr_factor(0.75, 0.5), 0.5)
    assert lr_factor(1.0, 0.5) == pytest.approx(0.0, abs=1e-12)
    vals = [lr_factor(p, 0.3) for p in np.linspace(0, 1, 50)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))


def test_one_optimisation_step_lowers_the_loss(textured_mesh):
    torch.manual_seed(0)  # weight init only; the data path takes explicit generators
    bank = synth_crops(textured_mesh, 16, 32, np.random.default_rng(0), tiny_synth_config(), progress=False)
    cfg = PoseTrainConfig(model=PoseModelConfig(input_size=32, patch_pnp=True))
    net = PoseNet(cfg.model)
    from texpose.pose.objects import ObjectModel

    objs = [ObjectModel.from_mesh(1, textured_mesh)]
    b = batch_tensors(bank, np.arange(16), "cpu")
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    net.train()
    losses = []
    for _ in range(4):
        terms = pose_losses(net(b["img"]), b, cfg, objs)
        assert set(terms) == {"mask", "xyz", "rot", "site", "total"}
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(float(terms["total"].detach()))
    assert losses[-1] < losses[0]


def test_freeze_batchnorm_keeps_running_statistics():
    net = PoseNet(PoseModelConfig(input_size=32))
    net.train()
    freeze_batchnorm(net)
    before = net.encoder.stem[1].running_mean.clone()
    net(torch.rand(4, 3, 32, 32) * 5)
    assert torch.equal(before, net.encoder.stem[1].running_mean)


def test_distractors_are_pasted_behind_the_target_only():
    from texpose.pose.augment import paste_distractors

    g = torch.Generator().manual_seed(0)
    n, s = 6, 32
    img = torch.rand(n, 3, s, s, generator=g)
    fg = torch.zeros(n, s, s, dtype=torch.bool)
    fg[:, 10:22, 10:22] = True
    use = torch.tensor([True] * 5 + [False])
    out = paste_distractors(img, fg, use, (0.8, 0.9), torch.Generator().manual_seed(3))
    m = fg.unsqueeze(1).expand_as(img)
    assert torch.equal(out[m], img[m])            # the target (its labels) untouched
    assert torch.equal(out[5], img[5])            # a sample not drawn is unchanged
    changed = (out[:5] - img[:5]).abs().sum(1) > 1e-6
    assert changed.float().mean() > 0.02          # some background now shows another object
    again = paste_distractors(img, fg, use, (0.8, 0.9), torch.Generator().manual_seed(3))
    assert torch.equal(out, again)
    # through the Augmenter: off by default, on with p_distractor
    cfg = AugmentConfig(brightness=0, contrast=0, saturation=0, hue=0, p_blur=0, noise_std=0)
    a = Augmenter(cfg)(img, fg, torch.Generator().manual_seed(1))
    b = Augmenter(AugmentConfig(**{**cfg.__dict__, "p_distractor": 1.0}))(img, fg, torch.Generator().manual_seed(1))
    assert torch.equal(a[m], b[m]) and not torch.equal(a, b)
