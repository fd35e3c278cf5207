"""A policy memorises a tiny synthetic dataset: the loss falls and predictions reach the targets."""

import torch
from conftest import TINY, lowdim_of, make_policy, synthetic_batch

from gelfusion import geometry
from gelfusion.schema import EEF_POS, EEF_ROT


def smooth_trajectories(batch: dict, seed: int) -> dict:
    """Replace the random actions with straight-line moves from the current pose (as demos are)."""
    g = torch.Generator().manual_seed(seed)
    obs, b = batch["obs"], batch["action"].shape[0]
    t = torch.linspace(0, 1, 16)[None, :, None]  # (1, 16, 1)
    pos = obs[EEF_POS][:, -1:] + t * (torch.rand(b, 1, 3, generator=g) - 0.5) * 0.2
    turn = (torch.rand(b, 1, 3, generator=g) - 0.5) * 0.5
    rot = geometry.axis_angle_to_rot6d(obs[EEF_ROT][:, -1:] + t * turn)
    grip = (torch.rand(b, 1, 1, generator=g) * 0.08).expand(b, 16, 1)
    return {"obs": obs, "action": torch.cat([pos, rot, grip], dim=-1)}


def test_policy_overfits_a_tiny_dataset():
    torch.manual_seed(0)
    overrides = [*TINY, "policy.unet.down_dims=[64,128]", "policy.unet.step_embed_dim=64"]
    policy = make_policy("gelfusion", "small", overrides)
    data = smooth_trajectories(synthetic_batch(policy.config, 4, seed=11), seed=3)
    policy.fit_normalizer(lowdim_of(data))
    # The 4 samples repeated 16x: more diffusion steps t per update, a smoother descent.
    batch = {
        "obs": {k: v.repeat(16, *[1] * (v.dim() - 1)) for k, v in data["obs"].items()},
        "action": data["action"].repeat(16, 1, 1),
    }
    optimizer = torch.optim.AdamW(policy.parameter_groups(1e-3, 1e-3, 0.0))
    policy.train()
    losses = []
    for _ in range(300):
        loss, _ = policy.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < first / 10, (first, last)

    policy.eval()
    predicted = policy.predict_action(data["obs"], seed=0, num_inference_steps=8)
    target = data["action"]
    error = (predicted[..., :3] - target[..., :3]).abs().mean()
    spread = (target[..., :3] - target[..., :3].mean((0, 1))).abs().mean()  # error of the mean
    assert error < 0.35 * spread, (error.item(), spread.item())
