"""Property tests of the safety filter and the runner: for any policy output (finite or not, any
shape, raising or hanging), every command that reaches the robot is inside the workspace box and
the speed and gripper limits, and any exception or hang ends with the robot stopped."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from gelfusion import schema
from gelfusion.errors import ConfigError, HardwareError
from gelfusion.geometry import axis_angle_to_matrix, axis_angle_to_rot6d
from gelfusion.hardware.camera import FrameBuffer
from gelfusion.hardware.robot import PoseCommand, RobotState
from gelfusion.hardware.runner import Runner, RunnerConfig
from gelfusion.hardware.safety import POSITIVE_LIMITS, SafeRobot, SafetyLimits
from gelfusion.hardware.sync import PoseBuffer, SyncConfig, Synchronizer

LIMITS = SafetyLimits(
    workspace_min=(-0.3, -0.3, 0.0),
    workspace_max=(0.3, 0.3, 0.4),
    max_linear_speed=0.2,
    max_angular_speed=1.0,
    gripper_min=0.0,
    gripper_max=0.05,
    max_gripper_force=15.0,
    policy_timeout_s=0.3,
)
START = PoseCommand(np.array([0.0, 0.0, 0.1]), np.zeros(3), 0.03)

# Any float64, NaN, inf and huge values included, and, separately, ordinary small values.
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
plain_float = st.floats(-2.0, 2.0)
values = st.one_of(any_float, plain_float)


def angle_between(r0, r1) -> float:
    R = axis_angle_to_matrix(np.asarray(r0, float)).T @ axis_angle_to_matrix(np.asarray(r1, float))
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def assert_within_limits(commands, sent_at, start=START):
    """Each sent command is in the box and gripper ranges, and moved no faster than the limits
    allow over the time since the previous sent command."""
    prev, prev_t = start, sent_at[0]
    assert len(sent_at) == len(commands) + 1
    for c, t in zip(commands, sent_at[1:], strict=True):
        credited = min(max(t - prev_t, 1e-4), LIMITS.max_command_dt_s)
        values = np.r_[c.pos, c.rotvec, c.gripper_width, c.gripper_force]
        assert np.all(np.isfinite(values))
        assert LIMITS.contains(c.pos, eps=0.0)
        assert np.linalg.norm(c.pos - prev.pos) <= LIMITS.max_linear_speed * credited + 1e-9
        assert angle_between(prev.rotvec, c.rotvec) <= LIMITS.max_angular_speed * credited + 1e-6
        assert LIMITS.gripper_min <= c.gripper_width <= LIMITS.gripper_max
        assert 0.0 <= c.gripper_force <= LIMITS.max_gripper_force
        prev, prev_t = c, t


class RecordingRobot:
    """Holds its last command; records what it was sent and whether it was stopped."""

    def __init__(self, force: float = 0.0):
        self._cmd, self.force = START, force
        self.commands: list[PoseCommand] = []
        self.stopped = threading.Event()

    def get_state(self) -> RobotState:
        c = self._cmd
        return RobotState(
            time.monotonic(), c.pos.copy(), c.rotvec.copy(), c.gripper_width, self.force
        )

    def command(self, cmd: PoseCommand) -> None:
        self._cmd = cmd
        self.commands.append(cmd)

    def stop(self) -> None:
        self.stopped.set()


# ---------------------------------------------------------------- the filter


command = st.tuples(
    st.lists(values, min_size=3, max_size=3),  # position
    st.lists(values, min_size=3, max_size=3),  # rotation vector
    values,  # gripper width
    values,  # gripper force
    st.floats(-1.0, 1.0),  # time step (negative: a clock going backwards)
    st.floats(0.0, 40.0),  # measured gripper force
)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(command, min_size=1, max_size=12))
def test_any_command_stream_reaches_the_robot_only_within_every_limit(stream):
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    now, sent_at = safe._last_t, [safe._last_t]
    for pos, rot, width, force, dt, measured in stream:
        now += dt
        robot.force = measured
        state = robot.get_state()
        if safe.command(PoseCommand(np.array(pos), np.array(rot), width, force), now, state):
            sent_at.append(now)
    assert_within_limits(robot.commands, sent_at)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(POSITIVE_LIMITS),
    st.one_of(st.just(float("nan")), st.just(float("inf")), st.floats(max_value=0.0)),
)
def test_a_limit_that_is_not_finite_and_positive_is_refused(name, value):
    with pytest.raises(ConfigError, match=name):
        SafetyLimits(**{name: value})


# ---------------------------------------------------------------- the runner


class FakeCamera:
    """Pushes frames into a FrameBuffer at 30 Hz from a thread."""

    def __init__(self, key):
        self.buffer = FrameBuffer(key, nominal_fps=30.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            next_t += 1.0 / 30.0
            self.buffer.push(np.zeros((24, 24, 3), np.uint8))

    def __enter__(self):
        self._thread.start()
        time.sleep(0.15)  # history for the T_o window
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)


def good_chunk(start):
    pos = np.asarray(start, float) + np.arange(16)[:, None] * np.array([0.01, 0.0, 0.0])
    rot = np.broadcast_to(axis_angle_to_rot6d(np.zeros(3)), (16, 6))
    return np.concatenate([pos, rot, np.full((16, 1), 0.03)], axis=1)[None]


# One policy call: ("ok",) a plausible chunk, ("array", a) any array, ("raise",), ("hang",).
array_output = hnp.arrays(
    np.float64,
    hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=17),
    elements=values,
)
chunk_output = hnp.arrays(np.float64, st.just((1, 16, 10)), elements=values)
behaviour = st.one_of(
    st.just(("ok",)),
    st.tuples(st.just("array"), st.one_of(array_output, chunk_output)),
    st.just(("raise",)),
    st.just(("hang",)),
)


class ScriptedPolicy:
    """Plays a script of behaviours, one per predict_action call (the warm-up is the first);
    after the script, plausible chunks. A hang lasts until `release` is set."""

    def __init__(self, script, release: threading.Event):
        self.script, self.calls, self.release = list(script), 0, release
        self.hung = self.raised = False

    def predict_action(self, obs):
        step = self.script[self.calls] if self.calls < len(self.script) else ("ok",)
        self.calls += 1
        time.sleep(0.01)
        if step[0] == "raise":
            self.raised = True
            raise RuntimeError("policy bug")
        if step[0] == "hang":
            self.hung = True
            self.release.wait(5.0)
        if step[0] == "array":
            return step[1]
        return good_chunk(obs[schema.EEF_POS][0, -1].numpy())


@settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(st.lists(behaviour, min_size=1, max_size=6))
def test_any_policy_behaviour_keeps_commands_within_limits_and_failures_stop_the_robot(script):
    release = threading.Event()
    policy = ScriptedPolicy(script, release)
    robot = RecordingRobot()
    safe = SafeRobot(robot, LIMITS)
    sent_at, send = [safe._last_t], safe.command

    def recording_send(cmd, now=None, state=None):
        sent = send(cmd, now, state)
        if sent is not None:
            sent_at.append(now)
        return sent

    safe.command = recording_send
    raised = None
    try:
        with FakeCamera(schema.CAMERA) as cam:
            sync = Synchronizer(
                {schema.CAMERA: cam.buffer}, PoseBuffer(), SyncConfig(tolerance_s=0.05)
            )
            config = RunnerConfig(
                control_hz=100.0, image_sizes={schema.CAMERA: (24, 24)}, warmup_timeout_s=0.3
            )
            runner = Runner(policy, safe, sync, config)
            try:
                runner.run(0.4)
            except (ConfigError, HardwareError, RuntimeError) as e:
                raised = e
    finally:
        release.set()
    assert_within_limits(robot.commands, sent_at)
    if raised is not None or policy.hung or policy.raised:
        assert robot.stopped.is_set() and safe.stopped
