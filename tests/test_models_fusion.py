"""Fusion modules: the visual feature passes through, attention weights are a distribution."""

import torch

from gelfusion.models.fusion import ConcatFusion, SelfAttentionFusion, VisionLedCrossAttention


def features(b=4, d=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, d, generator=g), [torch.randn(b, d, generator=g) for _ in range(2)]


def test_cross_attention_output_starts_with_the_visual_feature_exactly():
    visual, tactile = features()
    fused, _ = VisionLedCrossAttention(16)(visual, tactile)
    assert torch.equal(fused[:, :16], visual)


def test_cross_attention_weights_are_nonnegative_and_sum_to_one():
    visual, tactile = features(b=8)
    _, weights = VisionLedCrossAttention(16)(visual, tactile)
    assert weights.shape == (8, 3)
    assert (weights >= 0).all()
    torch.testing.assert_close(weights.sum(-1), torch.ones(8))


def test_cross_attention_attended_part_is_the_weighted_sum_of_values():
    visual, tactile = features()
    fusion = VisionLedCrossAttention(16)
    fused, weights = fusion(visual, tactile)
    values = fusion.value(torch.stack([visual, *tactile], dim=1))
    torch.testing.assert_close(fused[:, 16:], (weights[..., None] * values).sum(1))


def test_cross_attention_follows_the_tactile_input():
    visual, tactile = features()
    fusion = VisionLedCrossAttention(16)
    a, wa = fusion(visual, tactile)
    b, wb = fusion(visual, [tactile[0] * 3.0, tactile[1]])
    assert not torch.allclose(a[:, 16:], b[:, 16:]) and not torch.allclose(wa, wb)


def test_concat_fusion_is_plain_concatenation():
    visual, tactile = features()
    fused, weights = ConcatFusion(16)(visual, tactile)
    assert torch.equal(fused, torch.cat([visual, *tactile], -1)) and weights is None


def test_self_attention_mixes_modalities():
    visual, tactile = features()
    fusion = SelfAttentionFusion(16, num_heads=2).eval()
    a, _ = fusion(visual, tactile)
    b, _ = fusion(visual, [torch.randn(4, 16), tactile[1]])
    assert a.shape == (4, 48)
    assert not torch.allclose(a[:, :16], b[:, :16])  # the visual token saw the tactile change
