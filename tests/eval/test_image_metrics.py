import numpy as np
import pytest

from texpose.eval.image_metrics import masked_psnr, masked_ssim, white_balanced


def _img(seed=0, h=32, w=40):
    return np.random.default_rng(seed).uniform(0.1, 0.7, (h, w, 3)).astype(np.float32)


def test_masked_psnr_counts_only_mask_pixels():
    a = _img()
    b = a.copy()
    m = np.zeros(a.shape[:2], bool)
    m[:16] = True
    b[16:] = 0.0                       # outside the mask: ignored
    b[:16] += 0.1                      # inside: MSE 0.01 -> 20 dB
    assert masked_psnr(b, a, m) == pytest.approx(20.0, abs=1e-4)
    assert masked_psnr((a * 255).astype(np.uint8), (a * 255).astype(np.uint8), m) > 100
    with pytest.raises(ValueError, match="empty"):
        masked_psnr(a, b, np.zeros_like(m))


def test_white_balance_removes_a_per_channel_gain_only():
    t = _img(1)
    m = np.ones(t.shape[:2], bool)
    tinted = t * np.array([0.6, 0.9, 1.3], np.float32)
    assert masked_psnr(tinted, t, m) < 25
    assert masked_psnr(white_balanced(tinted, t, m), t, m) > 60
    # structure errors stay: a shuffled image is no better after balancing
    shuffled = t.reshape(-1, 3)[np.random.default_rng(2).permutation(t.shape[0] * t.shape[1])].reshape(t.shape)
    assert masked_psnr(white_balanced(shuffled, t, m), t, m) < 20


def test_masked_ssim_is_one_for_identical_images():
    a = _img(3)
    m = np.ones(a.shape[:2], bool)
    assert masked_ssim(a, a, m) == pytest.approx(1.0, abs=1e-4)
    assert masked_ssim(np.clip(a + np.random.default_rng(4).normal(0, 0.2, a.shape), 0, 1), a, m) < 0.8
