"""Shared fixtures: synthetic observation/action batches and tiny policies for fast tests."""

from __future__ import annotations

import os

# Before torch loads, and inherited by every subprocess a test starts (the `gelfusion` command keeps
# a thread count that the environment fixes).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

from gelfusion import geometry
from gelfusion.schema import ACTION, CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER

# One intra-op thread: on a shared 2-core machine, torch's 2 OpenMP threads spin on barriers while
# the other is descheduled, measured 10-80x slower than one thread; tests are small anyway.
torch.set_num_threads(1)

# Overrides that shrink the small preset further so a test trains in seconds (same structure).
TINY = [
    "policy.camera_shape=[32,32]",
    "policy.tactile_shape=[32,32]",
    "policy.vision.patch_size=16",
    "policy.vision.embed_dim=32",
    "policy.vision.depth=1",
    "policy.vision.num_heads=2",
    "policy.tactile.resnet_width=8",
    "policy.tactile.vit.embed_dim=32",
    "policy.tactile.vit.depth=1",
    "policy.tactile.vit.num_heads=2",
    "policy.tactile.vit.patch_size=16",
    "policy.unet.down_dims=[32,64]",
    "policy.unet.step_embed_dim=32",
    "policy.fusion.num_heads=2",
]


def synthetic_batch(policy_config, batch_size: int = 2, seed: int = 0) -> dict:
    """A random training batch in the dataset contract's format (absolute, real units)."""
    g = torch.Generator().manual_seed(seed)
    c = policy_config
    t_o, t_t, b = c.n_obs_steps, c.tactile_obs_steps, batch_size

    def rand(*shape, scale=1.0):
        return torch.rand(*shape, generator=g) * scale

    obs = {
        CAMERA: rand(b, t_o, 3, *c.camera_shape),
        GEL_LEFT: rand(b, t_t, 3, *c.tactile_shape),
        GEL_RIGHT: rand(b, t_t, 3, *c.tactile_shape),
        EEF_POS: rand(b, t_o, 3, scale=0.2) + torch.tensor([0.4, 0.0, 0.2]),
        EEF_ROT: rand(b, t_o, 3, scale=0.5) - 0.25,
        GRIPPER: rand(b, t_o, 1, scale=0.08),
    }
    pos = rand(b, c.action_horizon, 3, scale=0.2) + torch.tensor([0.4, 0.0, 0.2])
    rot = geometry.axis_angle_to_rot6d(rand(b, c.action_horizon, 3, scale=0.5) - 0.25)
    action = torch.cat([pos, rot, rand(b, c.action_horizon, 1, scale=0.08)], dim=-1)
    return {"obs": obs, ACTION: action}


def lowdim_of(batch: dict) -> dict:
    """The `fit_normalizer` input for a batch."""
    return {"obs": {k: batch["obs"][k] for k in (EEF_POS, EEF_ROT, GRIPPER)}, ACTION: batch[ACTION]}


def make_policy(preset: str = "gelfusion", size: str = "small", overrides=(), seed: int = 0):
    """A built policy with its normaliser fitted on a synthetic batch, in eval mode."""
    from gelfusion.config import load_preset
    from gelfusion.models.policy import GelFusionPolicy

    torch.manual_seed(seed)
    config = load_preset(preset, size, list(overrides))
    policy = GelFusionPolicy(config.policy, load_pretrained=False)
    policy.fit_normalizer(lowdim_of(synthetic_batch(config.policy, 8, seed=seed + 1)))
    return policy.eval()


@pytest.fixture
def tiny_policy():
    return make_policy("gelfusion", "small", TINY)
