"""Clutter backgrounds (texpose.pose.clutter): other CAD models ray cast in front of photo backgrounds."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from texpose.geometry.raycast import MeshRaycaster
from texpose.pose.augment import Augmenter
from texpose.pose.clutter import clutter_images, clutter_tensor
from texpose.pose.config import AugmentConfig, PoseModelConfig, PoseTrainConfig


def test_clutter_images_put_shaded_models_in_front_of_the_base(textured_mesh):
    casters = [MeshRaycaster(textured_mesh)]
    base = np.full((3, 48, 48, 3), 0.25)
    a = clutter_images(casters, 3, 48, 120.0, (300.0, 500.0), np.random.default_rng(1), base, (2, 3))
    b = clutter_images(casters, 3, 48, 120.0, (300.0, 500.0), np.random.default_rng(1), base, (2, 3))
    assert a.shape == (3, 48, 48, 3) and a.dtype == np.uint8 and np.array_equal(a, b)  # seeded
    changed = (a != 64).any(-1)
    assert changed.mean(axis=(1, 2)).min() > 0.02  # every image holds some model
    assert (~changed).mean() > 0.2                   # and keeps some background
    none = clutter_images(casters, 2, 48, 120.0, (300.0, 500.0), np.random.default_rng(1), base, (0, 0))
    assert (none == 64).all()
    t = clutter_tensor(a)
    assert t.shape == (3, 3, 48, 48) and 0 <= float(t.min()) and float(t.max()) <= 1


def test_augmenter_draws_clutter_backgrounds():
    pool = torch.zeros(2, 3, 64, 64)
    pool[:, 1] = 1.0  # pure green clutter
    aug = Augmenter(AugmentConfig(backgrounds="clutter", p_procedural=0.0, brightness=0, contrast=0, saturation=0,
                                  hue=0, p_blur=0, noise_std=0), pool)
    assert aug.max_window == 32
    x = aug(torch.full((4, 3, 16, 16), 0.5), torch.zeros(4, 16, 16), torch.Generator().manual_seed(0))
    assert torch.allclose(x[:, 1], torch.ones(4, 16, 16)) and float(x[:, 0].abs().max()) == 0
    with pytest.raises(ValueError, match="no clutter images given"):
        Augmenter(AugmentConfig(backgrounds="clutter"))


@pytest.mark.parametrize("kw, msg", [(dict(backgrounds="room"), "procedural, hdri, mixed or clutter"),
                                     (dict(clutter_images=0), "clutter_images must be >= 1"),
                                     (dict(clutter_objects=(4, 2)), "0 <= min <= max")])
def test_clutter_config_is_validated(kw, msg):
    with pytest.raises(ValueError, match=msg):
        AugmentConfig(**kw)


def test_train_pose_makes_clutter_once(lmo_root, tmp_path):
    from texpose.pose.run import train_pose

    cfg = PoseTrainConfig(obj_ids=[9], model=PoseModelConfig(input_size=32, width=8, decoder_width=16),
                          augment=AugmentConfig(backgrounds="clutter", clutter_images=3, clutter_size=32),
                          num_synth=4, iterations=2, batch_size=2, threads=1, workers=1)
    train_pose(cfg, lmo_root, tmp_path, progress=False)
    files = list(tmp_path.glob("clutter_*.npz"))
    assert len(files) == 1 and "1-5-6-8-10-11-12" in files[0].name  # the other models, not the duck
    with np.load(files[0]) as z:
        assert z["images"].shape == (3, 32, 32, 3)
    stamp = files[0].stat().st_mtime_ns
    train_pose(cfg, lmo_root, tmp_path, progress=False)  # resumed: the cache is read, not made again
    assert files[0].stat().st_mtime_ns == stamp
