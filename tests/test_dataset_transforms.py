"""stack_observations: raw per-step observations -> the policy's batched obs (eval/deployment)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gelfusion.data.transforms import stack_observations
from gelfusion.errors import ObservationError
from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GRIPPER

LOWDIM = [EEF_POS, EEF_ROT, GRIPPER]


def step(t: int, cam_px: int = 40, gel_px: int = 20) -> dict[str, np.ndarray]:
    """One raw observation whose values encode the step t."""
    return {
        CAMERA: np.full((cam_px, cam_px, 3), t, np.uint8),
        GEL_LEFT: np.full((gel_px, gel_px, 3), t, np.uint8),
        EEF_POS: np.array([t, 0, 0], np.float32),
        EEF_ROT: np.zeros(3, np.float32),
        GRIPPER: np.array([0.05], np.float32),
    }


def test_output_is_batched_resized_and_uses_the_tactile_horizon():
    obs = stack_observations(
        [step(t) for t in range(6)],
        {CAMERA: (32, 32), GEL_LEFT: (16, 16)},
        LOWDIM,
        n_obs_steps=2,
        tactile_obs_steps=3,
    )
    assert obs[CAMERA].shape == (1, 2, 3, 32, 32) and obs[CAMERA].dtype == torch.float32
    assert obs[GEL_LEFT].shape == (1, 3, 3, 16, 16)
    assert obs[EEF_POS].shape == (1, 2, 3) and obs[GRIPPER].shape == (1, 2, 1)
    assert obs[EEF_POS][0, :, 0].tolist() == [4, 5]
    assert (obs[GEL_LEFT][0, :, 0, 0, 0] * 255).round().tolist() == [3, 4, 5]


def test_short_history_repeats_its_first_step_as_the_dataset_pads():
    obs = stack_observations([step(7)], {CAMERA: (32, 32)}, LOWDIM, n_obs_steps=3, obs_stride=2)
    assert obs[EEF_POS][0, :, 0].tolist() == [7, 7, 7]


def test_missing_key_is_an_observation_error():
    history = [step(0)]
    del history[0][GRIPPER]
    with pytest.raises(ObservationError, match=r"missing 'robot0_gripper_width'"):
        stack_observations(history, {CAMERA: (32, 32)}, LOWDIM)


def test_float_image_is_an_observation_error():
    history = [step(0)]
    history[0][CAMERA] = history[0][CAMERA].astype(np.float32)
    with pytest.raises(ObservationError, match=r"camera0_rgb is \(40, 40, 3\) float32, expected"):
        stack_observations(history, {CAMERA: (32, 32)}, LOWDIM)


def test_wrong_lowdim_shape_is_an_observation_error():
    history = [step(0)]
    history[0][EEF_POS] = np.zeros(4, np.float32)
    with pytest.raises(ObservationError, match=r"robot0_eef_pos is \(4,\) float32"):
        stack_observations(history, {}, LOWDIM)
