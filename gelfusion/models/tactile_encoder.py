"""Geometric tactile channel: per-frame GelSight encoder, frames concatenated and projected to dim(F_v).

ResNet-18/34 trained from scratch with GroupNorm (BatchNorm statistics drift between training and
deployment at batch 1), its final map (512 x 7 x 7 at 224 px) pooled by a CLIP-style
AttentionPool2d; or a ViT's CLS token (the UMI-style baseline). Left and right sensors each get
their own `TactileEncoder`.
"""

from __future__ import annotations

import torch
from einops import rearrange
from torch import nn

from gelfusion.config import TactileEncoderConfig
from gelfusion.models.vision_encoder import VisionEncoder, group_norm

_RESNET_LAYERS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}


class ResNetAttentionPool(nn.Module):
    """(N, 3, H, W) in [0, 1] -> (N, 8 * width): ResNet trunk (no avgpool/fc) + AttentionPool2d."""

    def __init__(self, config: TactileEncoderConfig, img_size: tuple[int, int]):
        super().__init__()
        from timm.layers import AttentionPool2d
        from timm.models.resnet import BasicBlock, ResNet

        w = config.resnet_width
        # timm's ResNet with (64, 128, 256, 512) channels is torchvision's resnet18/34 layer for
        # layer; a narrower `width` keeps the structure for the small preset.
        self.trunk = ResNet(
            block=BasicBlock,
            layers=_RESNET_LAYERS[config.backbone],
            channels=(w, 2 * w, 4 * w, 8 * w),
            stem_width=w,
            norm_layer=group_norm,
            num_classes=0,
            global_pool="",
        )
        feat_size = (max(1, img_size[0] // 32), max(1, img_size[1] // 32))
        self.pool = AttentionPool2d(
            in_features=8 * w,
            feat_size=feat_size,
            out_features=8 * w,
            head_dim=config.pool_head_dim,
        )
        self.frame_dim = 8 * w

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        # channels_last: oneDNN's convolutions and max-pool run 1.4x faster so on CPU (measured)
        x = (frames * 2.0 - 1.0).contiguous(memory_format=torch.channels_last)
        fmap = self.trunk.forward_features(x)  # (N, 8w, H/32, W/32)
        return self.pool(fmap)


class TactileEncoder(nn.Module):
    """(B, T_t, 3, h, w) GelSight frames -> F_T (B, out_dim): per-frame features, concat, Linear."""

    def __init__(
        self,
        config: TactileEncoderConfig,
        img_size: tuple[int, int],
        n_frames: int,
        out_dim: int,
        load_pretrained: bool = True,
    ):
        super().__init__()
        if config.backbone == "vit":
            self.frames = VisionEncoder(config.vit, img_size, load_pretrained)
        else:
            self.frames = ResNetAttentionPool(config, img_size)
        self.frame_dim = self.frames.frame_dim
        self.n_frames = n_frames
        self.project = nn.Linear(n_frames * self.frame_dim, out_dim)

    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """(N, 3, h, w) -> (N, frame_dim): the per-frame part (cacheable across time steps)."""
        if isinstance(self.frames, VisionEncoder):
            return self.frames.encode_frames(frames)
        return self.frames(frames)

    def project_frames(self, frame_features: torch.Tensor) -> torch.Tensor:
        """(B, T_t, frame_dim) -> (B, out_dim)."""
        return self.project(rearrange(frame_features, "b t d -> b (t d)"))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b = images.shape[0]
        feats = self.encode_frames(rearrange(images, "b t c h w -> (b t) c h w"))
        return self.project_frames(rearrange(feats, "(b t) d -> b t d", b=b))
