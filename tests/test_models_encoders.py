"""Encoders: CLIP normalisation inside, local pretrained weights load, ResNet trunk as the paper's."""

import pytest
import torch

from gelfusion.config import TactileEncoderConfig, VitConfig
from gelfusion.errors import CheckpointError
from gelfusion.models.tactile_encoder import ResNetAttentionPool, TactileEncoder
from gelfusion.models.vision_encoder import VisionEncoder

SMALL_VIT = dict(patch_size=16, embed_dim=32, depth=1, num_heads=2)


def small_vit(**kw):
    return VitConfig(**{"pretrained": False, **SMALL_VIT, **kw})


def test_vision_encoder_applies_clip_normalisation():
    enc = VisionEncoder(small_vit(), (32, 32)).eval()
    x = torch.rand(2, 3, 32, 32)
    mean = torch.tensor([0.48145466, 0.4578275, 0.40821073]).view(1, 3, 1, 1)
    std = torch.tensor([0.26862954, 0.26130258, 0.27577711]).view(1, 3, 1, 1)
    torch.testing.assert_close(enc.encode_frames(x), enc.backbone((x - mean) / std))


def test_visual_feature_concatenates_one_cls_token_per_frame():
    enc = VisionEncoder(small_vit(), (32, 32)).eval()
    frames = torch.rand(2, 2, 3, 32, 32)
    feature = enc(frames)
    torch.testing.assert_close(feature[:, 32:], enc.encode_frames(frames[:, 1]))


@pytest.mark.parametrize("suffix", [".safetensors", ".pth"])
def test_pretrained_weights_load_from_a_local_file(tmp_path, suffix):
    source = VisionEncoder(small_vit(), (32, 32))
    state = source.backbone.state_dict()
    path = tmp_path / f"vit{suffix}"
    if suffix == ".safetensors":
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    else:
        torch.save({"state_dict": state}, path)
    loaded = VisionEncoder(small_vit(pretrained=True, weights=str(path)), (32, 32))
    for key, value in state.items():
        assert torch.equal(loaded.backbone.state_dict()[key], value), key


def test_mismatched_local_weights_are_a_checkpoint_error(tmp_path):
    from safetensors.torch import save_file

    save_file({"unrelated.weight": torch.zeros(3)}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(CheckpointError, match="does not match"):
        VisionEncoder(
            small_vit(pretrained=True, weights=str(tmp_path / "bad.safetensors")), (32, 32)
        )
    with pytest.raises(CheckpointError, match="not found"):
        VisionEncoder(small_vit(pretrained=True, weights=str(tmp_path / "none.pth")), (32, 32))


def test_paper_resnet18_trunk_is_torchvisions_with_groupnorm_and_a_512x7x7_map():
    import torchvision

    enc = ResNetAttentionPool(TactileEncoderConfig(), (224, 224)).eval()
    reference = torchvision.models.resnet18()
    n_ref = sum(p.numel() for n, p in reference.named_parameters() if not n.startswith("fc."))
    assert sum(p.numel() for p in enc.trunk.parameters()) == n_ref
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in enc.modules())
    with torch.no_grad():
        assert enc.trunk.forward_features(torch.rand(1, 3, 224, 224)).shape == (1, 512, 7, 7)


def test_tactile_feature_is_a_projection_of_all_frames():
    config = TactileEncoderConfig(resnet_width=8, pool_head_dim=32)
    enc = TactileEncoder(config, (32, 32), n_frames=3, out_dim=24).eval()
    frames = torch.rand(2, 3, 3, 32, 32)
    base = enc(frames)
    changed = frames.clone()
    changed[:, 0] = torch.rand(2, 3, 32, 32)  # the oldest frame matters too
    assert base.shape == (2, 24) and not torch.allclose(base, enc(changed))


def test_spatial_softmax_reads_out_where_the_feature_fires():
    """One hot cell in a 6x6 map: the keypoint is that cell's (x, y) in [-1, 1]."""
    from gelfusion.models.vision_encoder import SpatialSoftmax

    pool = SpatialSoftmax(channels=1, keypoints=1)
    with torch.no_grad():
        pool.keypoint_maps.weight.fill_(10.0)
        pool.keypoint_maps.bias.zero_()
    fmap = torch.zeros(1, 1, 6, 6)
    fmap[0, 0, 1, 4] = 5.0  # row 1, column 4
    grid = torch.linspace(-1, 1, 6)
    torch.testing.assert_close(pool(fmap), torch.tensor([[grid[4], grid[1]]]), atol=1e-4, rtol=0)
    fmap = torch.zeros(1, 1, 6, 6)  # a flat map: the centre
    torch.testing.assert_close(pool(fmap), torch.zeros(1, 2), atol=1e-6, rtol=0)


def test_resnet_spatial_wrist_encoder_tracks_a_moving_blob():
    """DP's wrist backbone: per-frame features of the right size, and they move with the scene."""
    cfg = VitConfig(
        backbone="resnet18_spatial", resnet_width=8, keypoints=4, embed_dim=None, output_stride=16
    )
    torch.manual_seed(0)
    enc = VisionEncoder(cfg, (64, 64)).eval()
    assert enc.frame_dim == 8  # 2 * keypoints without an embed_dim
    a, b = torch.zeros(1, 3, 64, 64), torch.zeros(1, 3, 64, 64)
    a[..., 8:14, 8:14] = 1.0
    b[..., 40:46, 44:50] = 1.0
    fa, fb = enc.encode_frames(a), enc.encode_frames(b)
    assert fa.shape == (1, 8)
    assert not torch.allclose(fa, fb, atol=1e-3)
    with pytest.raises(Exception, match="backbone"):
        VitConfig(backbone="resnet50")
