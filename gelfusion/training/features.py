"""Per-frame features of frozen encoders, computed once per store instead of once per sample.

With `policy.freeze_encoders` the wrist and GelSight encoders never change, so every stored frame
is encoded once (evaluation-mode transform: the same centre crop the policy sees at deployment),
and so is each frame's F_dyn pair (F_dyn is a fixed function of two frames). Training windows
gather rows of these tables and carry no images: a step costs the fusion and the UNet only.
"""

from __future__ import annotations

import numpy as np
import torch

from gelfusion.errors import ConfigError
from gelfusion.models.policy import DYNAMIC, FEATURES
from gelfusion.schema import CAMERA, TACTILE_KEYS
from gelfusion.tactile import dynamic_features

BATCH = 256  # frames per encoder call while caching


@torch.no_grad()
def frame_feature_tables(policy, dataset, device: torch.device) -> dict[str, torch.Tensor]:
    """Per stored frame: `key + FEATURES` (n_frames, frame_dim) for each image the policy encodes
    (the wrist camera; both GelSights when it fuses touch) and `key + DYNAMIC` (n_frames, 2), the
    F_dyn pair ending at that frame, for each GelSight when it uses the dynamic channel."""
    if dataset._frame_source != "cache":
        raise ConfigError(
            "policy.freeze_encoders caches features from frames held in memory: set "
            "data.cache_images=true (and a store that fits the frame cache)"
        )
    tables = {}
    for key in dataset.image_sizes:
        encode = key == CAMERA or policy.fusion is not None
        dynamic = key in TACTILE_KEYS and policy.config.use_dynamic
        if not (encode or dynamic):
            continue
        encoder = policy.frame_encoder(key)
        was_training = encoder.training
        encoder.eval()
        frames = dataset.images[key]  # (N, h, w, 3) uint8, resized once on load
        previous = dataset.previous_frames()  # (N,) the frame each one's F_dyn compares with
        feats, dyn = [], []
        for start in range(0, len(frames), BATCH):
            rows = slice(start, start + BATCH)
            x = dataset.transforms[key](np.asarray(frames[rows]), train=False)  # (n, 3, h, w)
            if encode:
                feats.append(encoder.encode_frames(x.to(device)).float().cpu())
            if dynamic:
                prev = dataset.transforms[key](np.asarray(frames[previous[rows]]), train=False)
                pair = torch.stack([prev, x], dim=1)  # (n, 2, 3, h, w)
                dyn.append(dynamic_features(pair, policy.config.dynamic_threshold)[:, 0])
        encoder.train(was_training)
        if encode:
            tables[key + FEATURES] = torch.cat(feats)  # (N, frame_dim)
        if dynamic:
            tables[key + DYNAMIC] = torch.cat(dyn)  # (N, 2)
    return tables
