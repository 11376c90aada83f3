import math

import torch

from texpose.texture.volume import composite


def test_constant_density_matches_beer_lambert():
    R, S = 4, 50
    sigma = torch.full((R, S), 2.0)
    delta = torch.full((R, S), 0.01)  # total length 0.5 -> opacity 1 - exp(-1)
    t = torch.linspace(100, 150, S).expand(R, S)
    rgb = torch.tensor([0.2, 0.4, 0.6]).expand(R, S, 3)
    c = composite(sigma, rgb, delta, t)
    assert torch.allclose(c.opacity, torch.full((R,), 1 - math.exp(-1.0)), atol=1e-5)
    assert torch.allclose(c.rgb, (1 - math.exp(-1.0)) * torch.tensor([0.2, 0.4, 0.6]), atol=1e-5)


def test_opaque_step_gives_surface_depth_and_colour():
    S = 20
    t = torch.arange(S, dtype=torch.float32)[None] + 200.0
    sigma = torch.zeros(1, S)
    sigma[0, 7:] = 1e4
    rgb = torch.zeros(1, S, 3)
    rgb[0, 7] = torch.tensor([1.0, 0.0, 0.0])
    rgb[0, 8:] = torch.tensor([0.0, 1.0, 0.0])  # hidden behind the surface
    c = composite(sigma, rgb, torch.full((1, S), 0.1), t)
    assert torch.allclose(c.depth, torch.tensor([207.0]), atol=1e-3)
    assert torch.allclose(c.rgb, torch.tensor([[1.0, 0.0, 0.0]]), atol=1e-4)


def test_transient_composite_nerfw():
    S = 10
    t = torch.arange(S, dtype=torch.float32)[None]
    delta = torch.full((1, S), 0.1)
    sig_s = torch.zeros(1, S)
    sig_s[0, 5] = 1e4
    sig_t = torch.zeros(1, S)
    sig_t[0, 3] = 1e4  # a transient occluder in front
    rgb_s = torch.full((1, S, 3), 0.5)
    rgb_t = torch.full((1, S, 3), 0.9)
    beta_t = torch.full((1, S), 2.0)
    c = composite(sig_s, rgb_s, delta, t, sig_t, rgb_t, beta_t, beta_min=0.05)
    assert torch.allclose(c.rgb, torch.full((1, 3), 0.9), atol=1e-4)
    assert torch.allclose(c.beta, torch.tensor([2.05]), atol=1e-4)
    c0 = composite(sig_s, rgb_s, delta, t, torch.zeros_like(sig_t), rgb_t, beta_t, beta_min=0.05)
    assert torch.allclose(c0.rgb, torch.full((1, 3), 0.5), atol=1e-4)
    assert torch.allclose(c0.beta, torch.tensor([0.05]), atol=1e-6)
