"""The dynamic channel F_dyn as the policy computes it: binarized change, spatial mean and variance."""

import torch
from conftest import TINY, make_policy, synthetic_batch

from gelfusion.tactile import DEFAULT_DIFF_THRESHOLD, dynamic_features


def test_identical_frames_give_exactly_zero():
    frame = torch.rand(2, 1, 3, 32, 32)
    assert torch.equal(dynamic_features(frame.expand(2, 3, 3, 32, 32)), torch.zeros(2, 2, 2))


def test_half_the_image_changed_gives_mean_half_variance_quarter():
    frames = torch.full((1, 2, 3, 32, 32), 0.2)
    frames[0, 1, :, :16] = 0.8  # top half brighter than the threshold
    torch.testing.assert_close(dynamic_features(frames), torch.tensor([[[0.5, 0.25]]]))


def test_changes_below_the_threshold_are_ignored():
    frames = torch.full((1, 2, 3, 16, 16), 0.5)
    frames[0, 1] += 0.5 * DEFAULT_DIFF_THRESHOLD
    assert torch.equal(dynamic_features(frames), torch.zeros(1, 1, 2))


def test_policy_condition_carries_both_sensors_dynamic_features():
    policy = make_policy("gelfusion", "small", TINY)
    batch = synthetic_batch(policy.config, 1)
    obs = batch["obs"]
    obs["gel_left_rgb"][:, 1] = obs["gel_left_rgb"][:, 0]  # no change on the left
    obs["gel_right_rgb"][:, 1] = 1.0 - obs["gel_right_rgb"][:, 0]
    cond, _, _ = policy.encode_observation(obs)
    start = cond.shape[1] - policy.proprio_dim - policy.dynamic_dim
    dyn = cond[0, start : start + policy.dynamic_dim]
    assert torch.equal(dyn[:2], torch.zeros(2))
    torch.testing.assert_close(dyn[2:], dynamic_features(obs["gel_right_rgb"])[0, 0])
