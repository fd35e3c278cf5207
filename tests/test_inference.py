"""The optimised predict_action computes what the reference computes (same noise, same actions)."""

import copy

import pytest
import torch
from conftest import TINY, make_policy

from gelfusion.commands.bench import observation_stream
from gelfusion.models.fast import FrameFeatureCache, MatmulConv1d, convs_as_matmuls


def normalised(policy, action, obs):
    _, reference = policy._poses(obs)
    return policy.normalizer.normalize("action", policy._actions_to_model(action, reference))


def run_episode(policy, n_calls=4, steps=4):
    stream = observation_stream(policy.config, torch.device("cpu"), seed=2)
    policy.reset()
    out = []
    for k in range(n_calls):
        obs = next(stream)
        out.append((obs, policy.predict_action(obs, seed=k, num_inference_steps=steps)))
    return out


@pytest.mark.parametrize("preset", ["gelfusion", "long_horizon_3"])
def test_fp32_optimised_path_matches_the_reference_bit_close(preset):
    reference = make_policy(preset, "small", TINY)
    fast = copy.deepcopy(reference).optimize_for_inference("fp32")
    for (_, a), (_, b) in zip(run_episode(reference), run_episode(fast)):
        torch.testing.assert_close(b, a, atol=1e-4, rtol=0)
    assert fast.frame_cache.hits > 0  # the sliding window was reused, not re-encoded


def test_bf16_optimised_path_stays_within_the_stated_tolerance():
    reference = make_policy("gelfusion", "small", TINY)
    fast = copy.deepcopy(reference).optimize_for_inference("bf16")
    for (obs, a), (_, b) in zip(run_episode(reference), run_episode(fast)):
        # stated tolerance: 0.25 in normalised action units ([-1, 1] range) for a random-init net
        diff = (normalised(reference, a, obs) - normalised(reference, b, obs)).abs()
        assert diff.max() < 0.25 and diff.mean() < 0.05, (diff.max(), diff.mean())


def test_frame_cache_encodes_only_new_frames_and_reset_clears_it():
    cache = FrameFeatureCache()
    calls = []

    def encode(frames):
        calls.append(frames.shape[0])
        return frames.mean(dim=(2, 3))  # (N, 3) stand-in feature

    frames = torch.rand(4, 3, 8, 8)
    first = cache.encode("cam", frames[None, 0:2], encode)
    second = cache.encode("cam", frames[None, 1:3], encode)
    assert calls == [2, 1]  # the second call encoded only the newest frame
    torch.testing.assert_close(second[:, 0], first[:, 1])
    torch.testing.assert_close(second, encode(frames[1:3])[None])
    cache.clear()
    cache.encode("cam", frames[None, 1:3], encode)
    assert calls[-2] == 2


def test_a_changed_pixel_is_a_cache_miss():
    cache = FrameFeatureCache()
    frames = torch.rand(1, 2, 3, 8, 8)
    cache.encode("cam", frames, lambda f: f.mean(dim=(2, 3)))
    edited = frames.clone()
    edited[0, 1, 0, 0, 0] += 1e-3
    out = cache.encode("cam", edited, lambda f: f.mean(dim=(2, 3)))
    torch.testing.assert_close(out[0, 1], edited[0, 1].mean(dim=(1, 2)))


@pytest.mark.parametrize("stride,kernel,padding", [(1, 5, 2), (2, 3, 1), (1, 1, 0)])
def test_matmul_conv_equals_conv1d(stride, kernel, padding):
    conv = torch.nn.Conv1d(12, 20, kernel, stride=stride, padding=padding)
    x = torch.randn(3, 12, 16)
    torch.testing.assert_close(MatmulConv1d(conv)(x), conv(x), atol=1e-5, rtol=1e-5)


def test_optimised_unet_keeps_the_reference_output():
    policy = make_policy("gelfusion", "small", TINY)
    unet = policy.unet
    x, cond = torch.randn(2, 16, 10), torch.randn(2, policy.cond_dim)
    with torch.no_grad():
        expected = unet(x, torch.tensor(7), cond)
        fast = convs_as_matmuls(copy.deepcopy(unet))
        assert not any(type(m) is torch.nn.Conv1d for m in fast.modules())
        torch.testing.assert_close(fast(x, torch.tensor(7), cond), expected, atol=1e-5, rtol=1e-5)
