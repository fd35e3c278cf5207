"""Per-frame features of frozen encoders, computed once per store instead of once per sample.

With `policy.freeze_encoders` the wrist and GelSight encoders never change, so every stored frame
is encoded once (evaluation-mode transform: the same centre crop the policy sees at deployment),
and so is each frame's F_dyn pair and F_con (fixed functions of the frames). Training windows
gather rows of these tables and carry no images: a step costs the fusion and the UNet only.

A cache of the evaluation view alone takes the training augmentation away: the head sees every
frame's one exact feature. With `views` V > 1 the tables hold V views of every frame: view 0 the
evaluation transform, views 1.. each one draw of the training augmentation (crop, and colour
jitter for the wrist camera) shared by all frames, so a window gathered from one view is
augmented as a window of frames would be, its F_dyn pairs included.
"""

from __future__ import annotations

import numpy as np
import torch

from gelfusion.errors import ConfigError
from gelfusion.models.policy import CONTACT, DYNAMIC, FEATURES
from gelfusion.schema import CAMERA, GEL_LEFT, TACTILE_KEYS
from gelfusion.tactile import contact_geometry, dynamic_features

BATCH = 256  # frames per encoder call while caching
KEY_SEEDS = {CAMERA: 0, **{k: 1 + i for i, k in enumerate(TACTILE_KEYS)}}  # a draw per key


def _view(transform, frames: np.ndarray, seed: int | None) -> torch.Tensor:
    """(n, 3, h, w) frames under the evaluation transform (seed None) or under the training
    augmentation drawn from `seed`, one draw for all n (the caller's RNG untouched)."""
    if seed is None:
        return transform(np.asarray(frames), train=False)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return transform(np.asarray(frames), train=True)


@torch.no_grad()
def frame_feature_tables(
    policy, dataset, device: torch.device, views: int = 1, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Per stored frame: `key + FEATURES` (n_frames, frame_dim) for each image the policy encodes
    (the wrist camera; both GelSights when it fuses touch) and `key + DYNAMIC` (n_frames, 2), the
    F_dyn pair ending at that frame, for each GelSight when it uses the dynamic channel, and
    `key + CONTACT` (n_frames, 3), its F_con, when it uses the contact channel. With `views` > 1
    each table is (views, n_frames, d): view 0 unaugmented, the others augmented (from `seed`)."""
    if views < 1:
        raise ConfigError(f"data.feature_views={views}: expected >= 1")
    if views == 1:
        return _view_tables(policy, dataset, device, None)
    per_view = [
        _view_tables(policy, dataset, device, None if v == 0 else seed * 7919 + v)
        for v in range(views)
    ]
    return {name: torch.stack([t[name] for t in per_view]) for name in per_view[0]}


def _view_tables(policy, dataset, device: torch.device, view_seed: int | None) -> dict:
    """One view's tables: the evaluation transform (`view_seed` None) or the training
    augmentation drawn from `view_seed`, the same draw for every frame of a key."""
    if dataset._frame_source != "cache":
        raise ConfigError(
            "policy.freeze_encoders caches features from frames held in memory: set "
            "data.cache_images=true (and a store that fits the frame cache)"
        )
    tables = {}
    for key in dataset.image_sizes:
        encode = key == CAMERA or policy.fusion is not None
        dynamic = key in TACTILE_KEYS and policy.config.use_dynamic
        contact = key in TACTILE_KEYS and policy.config.use_contact
        if not (encode or dynamic or contact):
            continue
        encoder = policy.frame_encoder(key) if encode else None  # vision-only has no gel encoder
        was_training = encoder is not None and encoder.training
        if encoder is not None:
            encoder.eval()
        frames = dataset.images[key]  # (N, h, w, 3) uint8, resized once on load
        previous = dataset.previous_frames()  # (N,) the frame each one's F_dyn compares with
        feats, dyn, con = [], [], []
        if contact:
            background = policy.contact_background[0 if key == GEL_LEFT else 1].cpu()
        transform = dataset.transforms[key]
        seed = None if view_seed is None else 4 * view_seed + KEY_SEEDS[key]
        for start in range(0, len(frames), BATCH):
            rows = slice(start, start + BATCH)
            x = _view(transform, frames[rows], seed)  # (n, 3, h, w)
            if encode:
                feats.append(encoder.encode_frames(x.to(device)).float().cpu())
            if dynamic:
                prev = _view(transform, frames[previous[rows]], seed)
                pair = torch.stack([prev, x], dim=1)  # (n, 2, 3, h, w)
                dyn.append(dynamic_features(pair, policy.config.dynamic_threshold)[:, 0])
            if contact:
                con.append(contact_geometry(x, background, policy.config.contact_threshold))
        if encoder is not None:
            encoder.train(was_training)
        if encode:
            tables[key + FEATURES] = torch.cat(feats)  # (N, frame_dim)
        if dynamic:
            tables[key + DYNAMIC] = torch.cat(dyn)  # (N, 2)
        if contact:
            tables[key + CONTACT] = torch.cat(con)  # (N, 3)
    return tables
