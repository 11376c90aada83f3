import torch

from texpose.texture.losses import PatchDiscriminator, d_loss, g_adv_loss, pretrain_loss, rec_loss, reg_loss
from texpose.texture.vgg import load_vgg_features


def test_rec_loss_values():
    rgb = torch.tensor([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    gt = torch.tensor([[0.7, 0.5, 0.5], [1.0, 1.0, 1.0]])
    beta = torch.tensor([0.1, 0.2])
    sig_t = torch.full((2, 4), 3.0)
    mask = torch.tensor([True, False])  # second ray outside M: ignored by the colour terms
    L = rec_loss(rgb, beta, sig_t, gt, mask, lambda_transient=0.01)
    assert torch.isclose(L["rec"], torch.tensor(0.04 / 0.01))
    assert torch.isclose(L["logbeta"], torch.log(torch.tensor(0.1)))
    assert torch.isclose(L["total"], torch.tensor(4.0) + torch.log(torch.tensor(0.1)) + 0.03)


def test_pretrain_loss_terms():
    rgb = torch.tensor([[0.2, 0.2, 0.2], [0.0, 0.0, 0.0]])
    gt = torch.tensor([[0.4, 0.2, 0.2], [0.0, 0.0, 0.0]])
    op = torch.tensor([0.5, 0.0])
    mask = torch.tensor([True, False])
    depth = torch.tensor([90.0, 0.0])
    dgt = torch.tensor([100.0, 0.0])
    L = pretrain_loss(rgb, op, depth, gt, mask, mask, dgt, 0.1, 0.1)
    assert torch.isclose(L["rgb"], torch.tensor(0.04 / 3))
    assert torch.isclose(L["mask"], torch.tensor(0.125))
    assert torch.isclose(L["depth"], torch.tensor(0.1))


def test_discriminator_r1_and_learning():
    torch.manual_seed(0)
    D = PatchDiscriminator(9, 16, 16)
    real = torch.rand(4, 9, 16, 16)
    fake = torch.rand(4, 9, 16, 16) * 0.2
    assert D(real).shape == (4,)
    loss, r1 = d_loss(D, real, fake, 10.0)
    assert r1 > 0 and torch.isfinite(loss)
    opt = torch.optim.RMSprop(D.parameters(), lr=1e-3)
    for _ in range(30):
        loss, _ = d_loss(D, real, fake, 1.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert D(real).mean() > D(fake).mean()  # it learned to tell them apart
    assert g_adv_loss(D, fake) > g_adv_loss(D, real)


def test_reg_loss_zero_at_target_and_padding_matters():
    vgg = load_vgg_features()
    torch.manual_seed(0)
    real = torch.rand(2, 3, 16, 16)
    syn = torch.rand(2, 3, 16, 16)
    M = torch.zeros(2, 1, 16, 16)
    M[..., 4:12, 4:12] = 1
    M_syn = torch.zeros(2, 1, 16, 16)
    M_syn[..., 2:14, 2:14] = 1
    P = M * real + M_syn * (1 - M) * syn  # exactly the padded target
    assert reg_loss(vgg, P, real, syn, M, M_syn) < 1e-8
    worse = reg_loss(vgg, M * real, real, syn, M, M_syn)  # no synthetic padding
    assert worse > 1e-3
