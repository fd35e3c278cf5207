"""Fusion of the visual feature F_v with the tactile features F_T^l, F_T^r (all of dimension D).

Each module maps (visual (B, D), [tactile_left, tactile_right] (B, D) each) to
(fused (B, out_dim), attention_weights (B, 3) or None).
"""

from __future__ import annotations

import torch
from torch import nn


class VisionLedCrossAttention(nn.Module):
    """The paper's fusion (Fig. 4): the visual query attends over [F_v, F_T^l, F_T^r].

    W = softmax(q k^T / sqrt(D)) with q from F_v and k from each modality; F_att = sum_i W_i v_i;
    F_fusion = concat(F_v, F_att), so the visual feature reaches the condition unchanged.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.query = nn.Linear(dim, dim)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.scale = dim**-0.5
        self.out_dim = 2 * dim

    def forward(self, visual: torch.Tensor, tactile: list[torch.Tensor]):
        tokens = torch.stack([visual, *tactile], dim=1)  # (B, 3, D): [F_v, F_T^l, F_T^r]
        q = self.query(visual)  # (B, D)
        k, v = self.key(tokens), self.value(tokens)  # (B, 3, D)
        weights = torch.softmax(torch.einsum("bd,bmd->bm", q, k) * self.scale, dim=-1)  # (B, 3)
        attended = torch.einsum("bm,bmd->bd", weights, v)  # F_att (B, D)
        return torch.cat([visual, attended], dim=-1), weights


class ConcatFusion(nn.Module):
    """Baseline without attention: concat(F_v, F_T^l, F_T^r)."""

    def __init__(self, dim: int):
        super().__init__()
        self.out_dim = 3 * dim

    def forward(self, visual: torch.Tensor, tactile: list[torch.Tensor]):
        return torch.cat([visual, *tactile], dim=-1), None


class SelfAttentionFusion(nn.Module):
    """ManiWAV-style baseline: a TransformerEncoderLayer over the modality tokens, outputs concatenated."""

    def __init__(self, dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        heads = num_heads if dim % num_heads == 0 else 1
        self.layer = nn.TransformerEncoderLayer(
            d_model=dim,
            nhead=heads,
            dim_feedforward=4 * dim,
            dropout=dropout,
            batch_first=True,
            norm_first=True,
        )
        # Which modality a token is: the layer is otherwise permutation-invariant.
        self.modality_embedding = nn.Parameter(torch.zeros(3, dim))
        self.out_dim = 3 * dim

    def forward(self, visual: torch.Tensor, tactile: list[torch.Tensor]):
        tokens = torch.stack([visual, *tactile], dim=1) + self.modality_embedding  # (B, 3, D)
        return self.layer(tokens).flatten(1), None  # (B, 3 * D)


def build_fusion(kind: str, dim: int, num_heads: int = 8, dropout: float = 0.0) -> nn.Module | None:
    """The fusion module for a config's `fusion.type` ('none': no tactile geometric channel)."""
    if kind == "cross_attention":
        return VisionLedCrossAttention(dim)
    if kind == "concat":
        return ConcatFusion(dim)
    if kind == "self_attention":
        return SelfAttentionFusion(dim, num_heads, dropout)
    return None
