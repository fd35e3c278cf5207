"""Wrist-camera encoder: a timm ViT (CLIP ViT-B/16 in the paper), CLS token per frame.

CLIP's mean/std normalisation is applied here, inside the encoder, so every caller feeds images
in [0, 1] (UMI forgets it when fine-tuning; we do not). Crop and resize are the dataset's job.
"""

from __future__ import annotations

from pathlib import Path

import torch
from einops import rearrange
from torch import nn

from gelfusion.config import VitConfig
from gelfusion.errors import CheckpointError, ConfigError


def _load_state_dict(path: str) -> dict[str, torch.Tensor]:
    """Read a .safetensors or .pth/.pt/.bin state dict (optionally wrapped in 'state_dict')."""
    file = Path(path).expanduser()
    if not file.is_file():
        raise CheckpointError(f"{file}: encoder weights file not found")
    if file.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(file))
    state = torch.load(str(file), map_location="cpu", weights_only=True)
    for wrapper in ("state_dict", "model"):
        if isinstance(state, dict) and wrapper in state and isinstance(state[wrapper], dict):
            state = state[wrapper]
    return state


def create_vit(config: VitConfig, img_size: tuple[int, int], load_pretrained: bool) -> nn.Module:
    """A timm ViT without classifier head whose forward returns the CLS token (B, embed_dim).

    `load_pretrained=False` skips weight loading (checkpoint restore, model summaries).
    """
    import timm

    from_hub = load_pretrained and config.pretrained and not config.weights
    kwargs = dict(num_classes=0, global_pool="token", img_size=tuple(img_size))
    kwargs.update(config.timm_overrides())
    try:
        model = timm.create_model(config.model_name, pretrained=from_hub, **kwargs)
    except RuntimeError as e:  # unknown model name
        raise ConfigError(f"vision model_name={config.model_name!r}: {e}") from None
    except Exception as e:  # download failure: no internet, no cache
        if not from_hub:
            raise
        raise CheckpointError(
            f"cannot download pretrained {config.model_name!r} ({type(e).__name__}); set "
            f"weights=<local .safetensors/.pth> or pretrained=false"
        ) from None
    if load_pretrained and config.pretrained and config.weights:
        state = _load_state_dict(config.weights)
        state = {k: v for k, v in state.items() if not k.startswith("head.")}  # CLIP projection
        missing, unexpected = model.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise CheckpointError(
                f"{config.weights}: does not match {config.model_name!r} "
                f"(missing {missing[:3]}, unexpected {unexpected[:3]})"
            )
    return model


def group_norm(channels: int, **factory) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group, as Diffusion Policy replaces BatchNorm."""
    return nn.GroupNorm(num_groups=max(1, channels // 16), num_channels=channels, **factory)


class SpatialSoftmax(nn.Module):
    """(N, C, h, w) feature map -> (N, 2K): the expected (x, y) in [-1, 1] of K learned keypoint
    maps (a 1x1 convolution, then a softmax over the map), as robomimic's SpatialSoftmax: a
    position read-out that a from-scratch network learns from few demonstrations."""

    def __init__(self, channels: int, keypoints: int):
        super().__init__()
        self.keypoint_maps = nn.Conv2d(channels, keypoints, kernel_size=1)
        self.keypoints = keypoints

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        n, _, h, w = fmap.shape
        logits = self.keypoint_maps(fmap).flatten(2)  # (N, K, h * w)
        attention = logits.softmax(dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=fmap.device, dtype=attention.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=fmap.device, dtype=attention.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        x = (attention * grid_x.reshape(1, 1, -1)).sum(-1)  # (N, K)
        y = (attention * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.stack([x, y], dim=-1).reshape(n, 2 * self.keypoints)


class ResNetSpatialSoftmax(nn.Module):
    """Diffusion Policy's from-scratch wrist encoder: a ResNet-18 trunk with GroupNorm, spatial
    softmax keypoints and a Linear to `embed_dim` (default 2 * keypoints): (N, 3, H, W) -> (N, d)."""

    def __init__(self, config: VitConfig):
        super().__init__()
        from timm.models.resnet import BasicBlock, ResNet

        w = config.resnet_width
        self.trunk = ResNet(
            block=BasicBlock,
            layers=(2, 2, 2, 2),
            channels=(w, 2 * w, 4 * w, 8 * w),
            stem_width=w,
            norm_layer=group_norm,
            output_stride=config.output_stride,
            num_classes=0,
            global_pool="",
        )
        self.pool = SpatialSoftmax(8 * w, config.keypoints)
        self.num_features = config.embed_dim or 2 * config.keypoints
        self.project = nn.Linear(2 * config.keypoints, self.num_features)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.contiguous(memory_format=torch.channels_last)  # oneDNN's fast layout on CPU
        return self.project(self.pool(self.trunk.forward_features(x)))


class VisionEncoder(nn.Module):
    """(B, T, 3, H, W) images in [0, 1] -> F_v (B, T * frame_dim): per-frame features concatenated
    (the ViT's CLS token, or the ResNet's projected keypoints)."""

    def __init__(self, config: VitConfig, img_size: tuple[int, int], load_pretrained: bool = True):
        super().__init__()
        if config.backbone == "resnet18_spatial":
            self.backbone = ResNetSpatialSoftmax(config)
        else:
            self.backbone = create_vit(config, img_size, load_pretrained)
        self.frame_dim = self.backbone.num_features
        # CLIP's normalisation (timm's pretrained_cfg carries it for the openai tags).
        cfg = getattr(self.backbone, "pretrained_cfg", {}) or {}
        mean = cfg.get("mean", (0.48145466, 0.4578275, 0.40821073))
        std = cfg.get("std", (0.26862954, 0.26130258, 0.27577711))
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    def encode_frames(self, frames: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, frame_dim): one CLS token per frame."""
        return self.backbone((frames - self.mean) / self.std)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b = images.shape[0]
        tokens = self.encode_frames(rearrange(images, "b t c h w -> (b t) c h w"))
        return rearrange(tokens, "(b t) d -> b (t d)", b=b)
