"""Encoders: EfficientNet-Lite0 loads the shipped ImageNet weights strictly and recognises a real
drill; both encoders give the pyramid PoseNet decodes; old checkpoints keep loading."""
import numpy as np
import pytest
import torch

from texpose.data.io import DataError
from texpose.pose.backbones import EfficientNetLite, ResNetEncoder, lite0_weights_path, load_lite0_imagenet
from texpose.pose.config import PoseModelConfig
from texpose.pose.model import PoseNet

POWER_DRILL = 740  # ImageNet class index


def test_lite0_classifier_uses_every_tensor_of_the_file():
    sd = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    m = EfficientNetLite(classifier=True)
    assert set(m.state_dict()) == set(sd) and len(sd) == 296
    load_lite0_imagenet(m)
    assert sum(p.numel() for p in m.parameters()) == pytest.approx(4.69e6, rel=0.01)
    for k, v in m.state_dict().items():
        assert torch.equal(v, sd[k]), k


def test_lite0_recognises_a_real_drill(lmo_scene):
    """The weights are genuine ImageNet weights: on crops of LM-O's driller photos the classifier
    ranks "power drill" in its top 5 (14 of 15 such crops when this was measured)."""
    import cv2

    m = load_lite0_imagenet(EfficientNetLite(classifier=True)).eval()
    crops = []
    for im in lmo_scene.image_ids[:40:8]:
        k = next(i for i, g in enumerate(lmo_scene.gt[im]) if g.obj_id == 8)
        x, y, w, h = lmo_scene.gt_info[im][k].bbox_visib
        s = int(max(w, h) * 1.2)
        cx, cy = x + w // 2, y + h // 2
        rgb = lmo_scene.rgb(im)
        pad = np.pad(rgb, ((s, s), (s, s), (0, 0)), mode="edge")
        crop = pad[cy + s - s // 2: cy + s + s // 2, cx + s - s // 2: cx + s + s // 2]
        crops.append(cv2.resize(crop, (224, 224), interpolation=cv2.INTER_AREA))
    x = torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).float() / 255.0
    with torch.no_grad():
        top5 = m(x).topk(5, dim=1).indices
    hits = int((top5 == POWER_DRILL).any(1).sum())
    assert hits >= 4, (hits, top5.tolist())


def test_truncated_lite0_loads_its_part_and_refuses_other_files(tmp_path):
    enc = load_lite0_imagenet(EfficientNetLite(last_block=10))
    assert enc.channels == [16, 24, 40, 112] and len(enc._blocks) == 11
    feats = enc(torch.rand(2, 3, 64, 64))
    assert [tuple(f.shape) for f in feats] == [(2, 16, 32, 32), (2, 24, 16, 16), (2, 40, 8, 8), (2, 112, 4, 4)]
    bad = tmp_path / "resnet.pth"
    torch.save(ResNetEncoder().state_dict(), bad)
    with pytest.raises(DataError, match="resnet.pth: no weights for"):
        load_lite0_imagenet(EfficientNetLite(last_block=10), bad)
    sd = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    sd["_blocks.3._project_conv.weight"] = sd["_blocks.3._project_conv.weight"][:10]
    torch.save(sd, tmp_path / "cut.pth")
    with pytest.raises(DataError, match="shape mismatch"):
        load_lite0_imagenet(EfficientNetLite(last_block=10), tmp_path / "cut.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a state dict")
    with pytest.raises(DataError, match="junk.pth: not a readable"):
        load_lite0_imagenet(EfficientNetLite(last_block=10), tmp_path / "junk.pth")


@pytest.mark.parametrize("backbone, size", [("resnet", 64), ("efficientnet-lite0", 64), ("efficientnet-lite0", 128)])
def test_posenet_maps_and_head_for_each_backbone(backbone, size):
    cfg = PoseModelConfig(input_size=size, backbone=backbone, num_objects=2, patch_pnp=True)
    net = PoseNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.rand(3, 3, size, size), torch.tensor([0, 1, 1]))
    s = size // 2
    assert out["mask_logits"].shape == (3, 1, s, s) and out["xyz"].shape == (3, 3, s, s)
    assert out["rot6d_allo"].shape == (3, 6) and out["site"].shape == (3, 3)


def test_pretrained_encoder_starts_from_imagenet_and_random_does_not():
    sd = torch.load(lite0_weights_path(), map_location="cpu", weights_only=True)
    k = "_blocks.4._depthwise_conv.weight"
    pre = PoseNet(PoseModelConfig(backbone="efficientnet-lite0")).state_dict()[f"encoder.{k}"]
    rnd = PoseNet(PoseModelConfig(backbone="efficientnet-lite0", pretrained=False)).state_dict()[f"encoder.{k}"]
    assert torch.equal(pre, sd[k]) and not torch.equal(rnd, sd[k])


def test_checkpoints_from_before_the_encoder_module_load():
    net = PoseNet(PoseModelConfig())
    old = {k.removeprefix("encoder."): v for k, v in net.state_dict().items()}  # stem.*, stages.*, lateral.*
    assert any(k.startswith("stem.") for k in old)
    fresh = PoseNet(PoseModelConfig())
    fresh.load_state_dict(old)
    assert all(torch.equal(a, b) for a, b in zip(fresh.state_dict().values(), net.state_dict().values()))
