"""Time sync against synthetic streams with known offsets and latencies."""

from __future__ import annotations

import numpy as np
import pytest

from gelfusion import schema
from gelfusion.hardware.camera import FrameBuffer
from gelfusion.hardware.sync import PoseBuffer, PoseSample, SyncConfig, Synchronizer, slerp_rotvec


def image(i: int) -> np.ndarray:
    return np.full((2, 2, 3), i, np.uint8)


def streams(gel_offset=0.004, robot_hz=100.0, n=30):
    """Main camera at 30 Hz from t=1; gel camera at 30 Hz shifted by gel_offset; robot moving along
    x at 0.1 m/s and rotating about z at 1 rad/s, sampled at robot_hz."""
    main, gel = FrameBuffer(schema.CAMERA), FrameBuffer(schema.GEL_LEFT)
    for i in range(n):
        main.push(image(i), 1.0 + i / 30)
        gel.push(image(100 + i), 1.0 + i / 30 + gel_offset)
    robot = PoseBuffer()
    for k in range(int(robot_hz * 1.2)):
        t = 0.9 + k / robot_hz
        robot.push(
            PoseSample(t, np.array([0.1 * t, 0, 0]), np.array([0, 0, 1.0 * t]), 0.02 + 0.01 * t)
        )
    return main, gel, robot


def test_other_cameras_contribute_their_nearest_frame():
    main, gel, robot = streams(gel_offset=0.012)
    sync = Synchronizer(
        {schema.CAMERA: main, schema.GEL_LEFT: gel}, robot, SyncConfig(tolerance_s=0.02)
    )
    obs = sync.at_index(10)
    assert obs.valid, obs.reason
    assert obs.data[schema.GEL_LEFT][0, 0, 0] == 110
    assert obs.offsets_s[schema.GEL_LEFT] == pytest.approx(0.012)


def test_robot_state_is_interpolated_at_the_main_camera_time():
    main, gel, robot = streams(robot_hz=7.0)  # coarse robot samples: interpolation matters
    sync = Synchronizer({schema.CAMERA: main}, robot, SyncConfig(tolerance_s=0.1))
    obs = sync.at_index(7)
    t = 1.0 + 7 / 30
    assert obs.timestamp == pytest.approx(t)
    np.testing.assert_allclose(obs.data[schema.EEF_POS], [0.1 * t, 0, 0], atol=1e-6)
    np.testing.assert_allclose(obs.data[schema.EEF_ROT], [0, 0, t], atol=1e-5)
    np.testing.assert_allclose(obs.data[schema.GRIPPER], [0.02 + 0.01 * t], atol=1e-6)


def test_per_stream_latencies_shift_each_stream_back_in_time():
    main, gel, robot = streams(gel_offset=0.030)  # gel frames arrive 30 ms late ...
    config = SyncConfig(
        tolerance_s=0.005,
        camera_latency_s={schema.GEL_LEFT: 0.030},  # ... because of a 30 ms capture latency
        robot_latency_s=0.050,
        gripper_latency_s=0.100,
    )
    sync = Synchronizer({schema.CAMERA: main, schema.GEL_LEFT: gel}, robot, config)
    obs = sync.at_index(12)
    assert obs.valid, obs.reason
    assert obs.data[schema.GEL_LEFT][0, 0, 0] == 112
    t = 1.0 + 12 / 30
    # a robot sample stamped t + 50 ms describes the pose at t
    np.testing.assert_allclose(obs.data[schema.EEF_POS], [0.1 * (t + 0.05), 0, 0], atol=1e-6)
    np.testing.assert_allclose(obs.data[schema.GRIPPER], [0.02 + 0.01 * (t + 0.1)], atol=1e-6)


def test_a_stream_beyond_tolerance_makes_the_observation_invalid():
    main, gel, robot = streams(gel_offset=0.016)
    sync = Synchronizer(
        {schema.CAMERA: main, schema.GEL_LEFT: gel}, robot, SyncConfig(tolerance_s=0.010)
    )
    obs = sync.at_index(5)
    assert not obs.valid
    assert "gel_left_rgb" in obs.reason


def test_robot_state_older_than_tolerance_makes_the_observation_invalid():
    main, gel, robot = streams()
    stale = PoseBuffer()
    for s in robot.samples()[:20]:  # robot stopped reporting at t = 1.09
        stale.push(s)
    sync = Synchronizer({schema.CAMERA: main}, stale, SyncConfig(tolerance_s=0.05))
    assert sync.at_index(0).valid
    obs = sync.at_index(20)
    assert not obs.valid and "robot state" in obs.reason


def test_slerp_follows_the_shortest_arc_through_pi():
    r = slerp_rotvec(np.array([0, 0, 3.0]), np.array([0, 0, -3.0]), 0.5)
    assert abs(np.linalg.norm(r) - np.pi) < 1e-6
