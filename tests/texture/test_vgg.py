import numpy as np
import pytest
import torch
import torch.nn.functional as F

from texpose.texture.vgg import CAFFE_MEAN_BGR, HEDEdges, load_vgg_features, read_hed_h5


@pytest.fixture(scope="module")
def hed_weights():
    return read_hed_h5()


def test_h5_layout_converted_to_oihw(hed_weights):
    w, b = hed_weights["conv1_1"]
    assert w.shape == (64, 3, 3, 3) and b.shape == (64,)
    assert hed_weights["conv3_3"][0].shape == (256, 256, 3, 3)
    assert hed_weights["fuse"][0].shape == (1, 5, 1, 1)


def test_conv1_1_is_a_plain_correlation_of_caffe_input(hed_weights):
    """conv1_1 response at one pixel equals the correlation computed by hand from the
    raw HWIO kernel on BGR-minus-mean input (pins transpose, channel order, mean)."""
    import h5py
    from texpose.texture.vgg import hed_weights_path

    with h5py.File(hed_weights_path(), "r") as f:
        k_hwio = np.asarray(f["block1/layers/conv2d/vars/0"])
        bias = np.asarray(f["block1/layers/conv2d/vars/1"])
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0, 1, (1, 3, 8, 8)).astype(np.float32)
    vgg = load_vgg_features()
    x = vgg.preprocess(torch.from_numpy(rgb))
    y = vgg.convs[0](x)[0].detach().numpy()  # (64, 8, 8)
    bgr = rgb[0, ::-1].transpose(1, 2, 0) * 255.0 - np.array(CAFFE_MEAN_BGR)  # (8, 8, 3) HWC
    r, c = 4, 3
    patch = bgr[r - 1:r + 2, c - 1:c + 2]  # (3, 3, 3) HWI
    manual = np.einsum("hwi,hwio->o", patch, k_hwio) + bias
    assert np.allclose(y[:, r, c], manual, rtol=1e-4, atol=1e-3)
    # a first-layer VGG bank: some filters respond to a vertical edge, not to flat colour
    flat = torch.full((1, 3, 16, 16), 0.5)
    edge = flat.clone()
    edge[..., 8:] = 1.0
    yf = vgg.convs[0](vgg.preprocess(flat))[0, :, 4:12, 4:12]
    ye = vgg.convs[0](vgg.preprocess(edge))[0, :, 4:12, 4:12]
    assert (ye - yf).abs().amax() > 20 * (yf.std(dim=(1, 2)).amax() + 1e-3)


def test_hed_edges_on_a_white_square():
    hed = HEDEdges()
    x = torch.zeros(1, 3, 64, 64)
    x[..., 16:48, 16:48] = 1.0
    p, sides = hed(x)
    p = p[0, 0]
    assert len(sides) == 5
    border = torch.cat([p[16:48, 16], p[16:48, 47], p[16, 16:48], p[47, 16:48]])
    assert border.mean() > 0.8  # strong on the border
    assert p[24:40, 24:40].max() < 0.05  # ~0 inside
    # flat background between the image rim (padding is an edge too) and the square
    assert p[7:10, 28:36].max() < 0.1 and border.mean() > 10 * p[7:10, 28:36].mean()


def test_features_shape_prerelu_and_vgg19_state_dict(tmp_path):
    vgg = load_vgg_features()
    f = vgg(torch.rand(2, 3, 16, 16))
    assert f.shape == (2, 256, 4, 4)
    assert (f < 0).any()  # conv3_3 taken before the ReLU
    # a torchvision-format VGG19 state dict loads into the same extractor
    sd = {}
    chans = [(3, 64), (64, 64), (64, 128), (128, 128), (128, 256), (256, 256), (256, 256)]
    for i, (ci, co) in zip([0, 2, 5, 7, 10, 12, 14], chans):
        sd[f"features.{i}.weight"] = torch.randn(co, ci, 3, 3) * 0.05
        sd[f"features.{i}.bias"] = torch.zeros(co)
    p = tmp_path / "vgg19.pth"
    torch.save(sd, p)
    v19 = load_vgg_features(p)
    assert v19.style == "torchvision"
    assert torch.equal(v19.convs[6].weight, sd["features.14.weight"])
    x = torch.rand(1, 3, 16, 16)
    h = (x - torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)) / torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    ref = F.conv2d(h, sd["features.0.weight"], padding=1)
    assert torch.allclose(v19.convs[0](v19.preprocess(x)), ref, atol=1e-5)
    with pytest.raises(ValueError, match="VGG19"):
        torch.save({"a": torch.zeros(1)}, tmp_path / "bad.pth")
        load_vgg_features(tmp_path / "bad.pth")
