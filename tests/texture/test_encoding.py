import torch

from texpose.texture.encoding import HashGrid


def test_dense_level_interpolates_a_linear_field_exactly():
    # one dense level: table = a linear function of the vertex position -> trilinear
    # interpolation must give the same linear function anywhere in the cube
    g = HashGrid(levels=1, features=1, log2_table=12, base_res=8, max_res=8)
    assert g.dense == [True]
    r = g.res[0]
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r + 1)] * 3, indexing="ij"), -1).reshape(-1, 3).float()
    coef = torch.tensor([0.3, -1.2, 2.0])
    with torch.no_grad():
        g.table[:, 0] = (ijk / r) @ coef
    x = torch.rand(500, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    expect = ((x + 1) / 2) @ coef
    assert torch.allclose(g(x)[:, 0], expect, atol=1e-5)


def test_hashed_levels_and_gradients_are_local():
    g = HashGrid(levels=4, features=2, log2_table=10, base_res=4, max_res=64)
    assert g.dense[0] and not g.dense[-1]  # coarse levels dense, fine ones hashed
    x = torch.tensor([[0.1, -0.3, 0.5]])
    y = g(x)
    assert y.shape == (1, g.out_dim) == (1, 8)
    y.sum().backward()
    touched = (g.table.grad.abs().sum(1) > 0).sum().item()
    assert 4 <= touched <= 4 * 8  # at most 8 corners per level (hash collisions may merge)
    # at a grid vertex of every level the output is that vertex's entry: continuity
    # across cells -> tiny moves change the output only a little
    e = g(x + 1e-4)
    assert (e - y).abs().max() < 1e-3


def test_gradients_repeat_to_the_last_bit_on_several_threads():
    """The same seed, the same texture: the table's gradient, accumulated over many points sharing
    vertices, must not depend on how the threads interleave (``table[idx]``'s backward did: ~1e-6)."""
    g = HashGrid(levels=8, features=2, log2_table=17, base_res=16, max_res=512)
    x = torch.rand(200_000, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1
    w = torch.linspace(0, 1, g.out_dim)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(3):
            g.zero_grad()
            (g(x) * w).sum().backward()
            grads.append(g.table.grad.clone())
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(grads[0], a) for a in grads[1:])
