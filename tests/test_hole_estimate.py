"""`benchmarks/hole_estimate.py`: the label head's TCP-frame reading placed in the world with the
recorded TCP pose, and the running mean and median of what has been seen."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from gelfusion import schema
from gelfusion.collect import collect
from gelfusion.config import load_preset
from gelfusion.data.episodes import EpisodeStore
from gelfusion.geometry import matrix_to_axis_angle
from gelfusion.models.encoder_file import save_encoders
from gelfusion.models.label_head import LabelHead
from gelfusion.models.normalizer import symlog
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.pretrain import tactile_trunk
from gelfusion.sim import get_task

_PATH = Path(__file__).parents[1] / "benchmarks" / "hole_estimate.py"
_spec = importlib.util.spec_from_file_location("hole_estimate", _PATH)
hole_estimate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hole_estimate)


class _Features(torch.nn.Module):
    frame_dim = 8

    def encode_frames(self, images):  # (N, 3, H, W) -> (N, 8)
        return torch.zeros(len(images), self.frame_dim)


class _Policy:
    vision = _Features()


class _Identity:
    def __call__(self, frames, train=False):
        return torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255


def test_the_tcp_frame_reading_is_placed_in_the_world_with_the_tcp_pose():
    spec = get_task("insertion").labels()[1].vision
    head = LabelHead(8, 4, spec, symlog_scale=0.02).eval()
    torch.nn.init.zeros_(head.mlp[-1].weight)
    names = [n for n, _ in spec]
    reading = {"hole_x": 0.05, "hole_y": -0.02, "hole_z": 0.15}  # in the TCP frame
    with torch.no_grad():
        for n, v in reading.items():
            head.mlp[-1].bias[names.index(n)] = symlog(torch.tensor(v), 0.02)
    # the TCP upright (its z down) and turned 90 degrees about the world's vertical
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    rot = np.asarray(matrix_to_axis_angle(torch.as_tensor(R)), dtype=np.float32)
    ep = {
        schema.CAMERA: np.zeros((3, 16, 16, 3), np.uint8),
        schema.EEF_POS: np.array([[0.4, 0.1, 0.3]] * 3, np.float32),
        schema.EEF_ROT: np.stack([rot] * 3),
    }
    est = hole_estimate.world_estimates(_Policy(), head, _Identity(), ep)
    want = R @ np.array([0.05, -0.02, 0.15]) + np.array([0.4, 0.1, 0.3])
    assert np.allclose(est, want[:2], atol=1e-5)  # (3, 2): the world xy of every frame


def test_running_mean_and_median_remember_every_frame_so_far():
    est = np.array([[0.0, 0.0], [2.0, 2.0], [10.0, 4.0]])
    mean, median = hole_estimate.running(est)
    assert np.allclose(mean, [[0, 0], [1, 1], [4, 2]])
    assert np.allclose(median, [[0, 0], [1, 1], [2, 2]])


def test_an_encoder_of_another_width_is_read_with_its_overrides(tmp_path, capsys):
    """An encoder pretrained with preset overrides (a wider wrist ResNet) is refused in one line
    without them and read with them: the table covers every frame of the store."""

    wide = ["policy.vision.resnet_width=8"]
    cfg = load_preset("vision_only", "small", wide, task="insertion").policy
    policy = GelFusionPolicy(cfg, False)
    spec = get_task("insertion").labels()[1].vision
    head = LabelHead(policy.vision.frame_dim, 16, spec, symlog_scale=0.02)
    enc = save_encoders(
        tmp_path / "e.safetensors", policy.vision, tactile_trunk(cfg), cfg, {}, head
    )
    store = tmp_path / "s.zarr"
    collect("insertion", store, episodes=1, progress=False)
    argv = ["--encoders", str(enc), "--data", str(store), "--episodes", "1"]
    with pytest.raises(SystemExit) as err:
        hole_estimate.main(argv)
    assert str(err.value).startswith("error:") and "\n" not in str(err.value)
    assert hole_estimate.main([*argv, *wide]) == 0
    out = capsys.readouterr().out
    frames = len(EpisodeStore(store).get_episode(0, [schema.CAMERA])[schema.CAMERA])
    assert f"1 episodes, {frames} frames" in out and "labels hole_x, hole_y, hole_z" in out
    assert hole_estimate.main([*argv, *wide, "--near"]) == 0
    assert "labels hole_near_x, hole_near_y, hole_z" in capsys.readouterr().out
    # a file whose head predates the near-hole labels: refused in one line with --near
    old = LabelHead(policy.vision.frame_dim, 16, spec[:7], symlog_scale=0.02)
    older = save_encoders(
        tmp_path / "o.safetensors", policy.vision, tactile_trunk(cfg), cfg, {}, old
    )
    argv[1] = str(older)
    with pytest.raises(SystemExit, match="no hole_near_x, hole_near_y") as err:
        hole_estimate.main([*argv, *wide, "--near"])
    assert "\n" not in str(err.value)
