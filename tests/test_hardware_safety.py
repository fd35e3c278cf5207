"""Every safety limit under adversarial commands: nothing out of bounds ever reaches the robot."""

from __future__ import annotations

import numpy as np
import pytest

from gelfusion.errors import ConfigError, HardwareError
from gelfusion.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from gelfusion.hardware.robot import PoseCommand, RobotState
from gelfusion.hardware.safety import SafeRobot, SafetyLimits, Watchdog

LIMITS = SafetyLimits(
    workspace_min=(-0.2, -0.2, 0.0),
    workspace_max=(0.2, 0.2, 0.3),
    max_linear_speed=0.1,
    max_angular_speed=0.5,
    gripper_min=0.0,
    gripper_max=0.05,
    max_gripper_force=15.0,
)


class RecordingRobot:
    """A robot that records every command it receives and reports a fixed state."""

    def __init__(self, pos=(0.0, 0.0, 0.1), force=0.0):
        self.state = RobotState(0.0, np.array(pos, float), np.zeros(3), 0.03, force)
        self.commands: list[PoseCommand] = []
        self.stops = 0

    def get_state(self) -> RobotState:
        return self.state

    def command(self, cmd: PoseCommand) -> None:
        self.commands.append(cmd)

    def stop(self) -> None:
        self.stops += 1


def cmd(pos=(0, 0, 0.1), rot=(0, 0, 0), width=0.03, force=5.0) -> PoseCommand:
    return PoseCommand(np.array(pos, float), np.array(rot, float), width, force)


def angle_between(r0, r1) -> float:
    return float(
        np.linalg.norm(matrix_to_axis_angle(axis_angle_to_matrix(r0).T @ axis_angle_to_matrix(r1)))
    )


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_commands_never_reach_the_robot(bad):
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    for field in range(8):
        values = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.03, 5.0]
        values[field] = bad
        assert safe.command(cmd(values[:3], values[3:6], values[6], values[7]), now=1.0) is None
    assert robot.commands == []
    assert safe.report.rejected["non-finite"] == 8


def test_huge_position_jump_is_limited_to_max_linear_speed():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    t0 = safe._last_t
    sent = safe.command(cmd(pos=(0.15, 0.0, 0.1)), now=t0 + 0.01)
    assert np.linalg.norm(sent.pos - [0, 0, 0.1]) == pytest.approx(0.1 * 0.01)
    assert safe.report.clipped["linear speed"] == 1


def test_pose_outside_the_workspace_is_clipped_into_the_box():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    t = safe._last_t
    for k in range(1, 400):  # push towards (5, -5, -1) for 4 s: ends on the box corner
        safe.command(cmd(pos=(5.0, -5.0, -1.0)), now=t + 0.01 * k)
    np.testing.assert_allclose(robot.commands[-1].pos, [0.2, -0.2, 0.0], atol=1e-9)
    assert all(LIMITS.contains(c.pos) for c in robot.commands)


def test_rotation_step_is_limited_to_max_angular_speed():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    sent = safe.command(cmd(rot=(0, 0, 3.0)), now=safe._last_t + 0.02)
    assert angle_between(np.zeros(3), sent.rotvec) == pytest.approx(0.5 * 0.02, rel=1e-6)
    assert safe.report.clipped["angular speed"] == 1


def test_gripper_width_and_force_are_clamped_to_their_limits():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    sent = safe.command(cmd(width=0.5, force=300.0), now=safe._last_t + 0.01)
    assert sent.gripper_width == 0.05 and sent.gripper_force == 15.0
    sent = safe.command(cmd(width=-1.0, force=-3.0), now=safe._last_t + 0.01)
    assert sent.gripper_width == 0.0 and sent.gripper_force == 0.0


def test_gripper_does_not_close_further_while_measured_force_is_over_the_limit():
    robot = RecordingRobot(force=40.0)
    safe = SafeRobot(robot, LIMITS)
    sent = safe.command(cmd(width=0.0), now=safe._last_t + 0.01, state=robot.get_state())
    assert sent.gripper_width == pytest.approx(0.03)
    sent = safe.command(cmd(width=0.045), now=safe._last_t + 0.01, state=robot.get_state())
    assert sent.gripper_width == pytest.approx(0.045)  # opening is allowed


def test_random_adversarial_stream_keeps_every_command_within_all_limits():
    rng = np.random.default_rng(0)
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    t, dt = safe._last_t, 0.01
    sent_at = []
    for k in range(800):
        kind = k % 4
        pos = rng.normal(0, [0.01, 1.0, 100.0, 1e6][kind], 3)
        rot = rng.normal(0, [0.1, 3.0, 30.0, 1e3][kind], 3)
        if rng.random() < 0.05:
            pos[rng.integers(3)] = np.nan
        now = t + dt * (k + 1)
        if safe.command(cmd(pos, rot, rng.normal(0.02, 0.1), rng.normal(0, 100)), now=now):
            sent_at.append(now)
    prev, prev_t = PoseCommand(np.array([0, 0, 0.1]), np.zeros(3), 0.03), t
    for c, now in zip(robot.commands, sent_at, strict=True):
        elapsed = now - prev_t  # longer after a rejected (NaN) command
        assert LIMITS.contains(c.pos)
        assert np.linalg.norm(c.pos - prev.pos) <= LIMITS.max_linear_speed * elapsed + 1e-9
        assert angle_between(prev.rotvec, c.rotvec) <= LIMITS.max_angular_speed * elapsed + 1e-6
        assert 0.0 <= c.gripper_width <= 0.05 and 0.0 <= c.gripper_force <= 15.0
        prev, prev_t = c, now
    assert len(robot.commands) > 650


def test_emergency_stop_latches_and_refuses_every_later_command():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    safe.stop("operator e-stop")
    safe.stop("again")
    assert robot.stops == 1 and safe.report.stopped == "operator e-stop"
    assert safe.command(cmd(), now=safe._last_t + 0.01) is None
    assert robot.commands == []


def test_watchdog_reports_sources_late_beyond_their_bound_including_silent_ones():
    wd = Watchdog({"camera": 0.1, "policy": 1.0}, start=0.0)
    wd.feed("camera", 0.5)
    assert wd.late(0.55) == []
    late = wd.late(1.2)
    assert len(late) == 2 and late[0].startswith("camera late by 700 ms")


def test_robot_outside_the_workspace_refuses_to_start():
    with pytest.raises(HardwareError, match="outside the workspace box"):
        SafeRobot(RecordingRobot(pos=(0.0, 0.0, 0.5)), LIMITS)


def test_inverted_workspace_box_is_a_config_error():
    with pytest.raises(ConfigError, match="workspace_min"):
        SafetyLimits(workspace_min=(0, 0, 1), workspace_max=(1, 1, 0.5))


def test_a_pause_does_not_license_one_long_jump():
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    sent = safe.command(cmd(pos=(0.2, 0.0, 0.1)), now=safe._last_t + 10.0)  # 10 s without commands
    step = np.linalg.norm(sent.pos - [0, 0, 0.1])
    assert step == pytest.approx(LIMITS.max_linear_speed * LIMITS.max_command_dt_s)
