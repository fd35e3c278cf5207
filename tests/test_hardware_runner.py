"""Runner scheduling with fake slow and adversarial policies against fake sensors and robot."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from gelfusion import schema
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.hardware.camera import FrameBuffer
from gelfusion.hardware.robot import PoseCommand, RobotState
from gelfusion.hardware.runner import Runner, RunnerConfig
from gelfusion.hardware.safety import SafeRobot, SafetyLimits
from gelfusion.hardware.schedule import ActionSchedule
from gelfusion.hardware.sync import PoseBuffer, SyncConfig, Synchronizer

LIMITS = SafetyLimits(
    workspace_min=(-0.3, -0.3, 0.0),
    workspace_max=(0.3, 0.3, 0.4),
    max_linear_speed=0.2,
    policy_timeout_s=0.6,
)


def chunk(start, velocity=(0.01, 0, 0), n=16, width=0.03) -> np.ndarray:
    """(n, 10) absolute actions moving from `start` by `velocity` per action step."""
    pos = np.asarray(start, float) + np.arange(n)[:, None] * np.asarray(velocity, float)
    rot = np.broadcast_to(axis_angle_to_rot6d(np.zeros(3)), (n, 6))
    return np.concatenate([pos, rot, np.full((n, 1), width)], axis=1)


# ---------------------------------------------------------------- schedule


def test_actions_due_before_arrival_plus_latency_are_dropped():
    s = ActionSchedule(action_dt=0.1, exec_latency_s=0.05)
    kept = s.add_chunk(obs_time=10.0, actions=chunk([0, 0, 0.1]), arrival=10.32)
    assert kept == 16 - 4  # due at 10.0 .. 10.3 < 10.37
    assert s.stats.dropped_actions == 4 and s.stats.late_chunks == 0


def test_a_chunk_entirely_in_the_past_goes_to_its_last_action():
    s = ActionSchedule(action_dt=0.1)
    s.add_chunk(obs_time=10.0, actions=chunk([0, 0, 0.1]), arrival=12.0)
    assert s.stats.late_chunks == 1
    np.testing.assert_allclose(s.sample(13.0).pos, [0.15, 0, 0.1])


def test_targets_are_interpolated_between_actions_at_the_control_rate():
    s = ActionSchedule(action_dt=0.1)
    s.add_chunk(obs_time=0.0, actions=chunk([0, 0, 0.1]), arrival=0.0)
    for t in np.arange(0.0, 1.0, 0.01):  # 100 Hz samples of a 10 Hz chunk
        np.testing.assert_allclose(s.sample(t).pos, [0.1 * t, 0, 0.1], atol=1e-9)


def test_a_new_chunk_starts_from_the_current_target_not_a_jump():
    s = ActionSchedule(action_dt=0.1)
    s.add_chunk(obs_time=0.0, actions=chunk([0, 0, 0.1]), arrival=0.0)
    s.add_chunk(obs_time=0.45, actions=chunk([0.1, 0, 0.1]), arrival=0.5)  # first kept at 0.55
    np.testing.assert_allclose(s.sample(0.5).pos, [0.05, 0, 0.1], atol=1e-9)
    np.testing.assert_allclose(s.sample(0.55).pos, [0.11, 0, 0.1], atol=1e-9)


def test_temporal_ensembling_averages_overlapping_chunks_oldest_weighted_most():
    s = ActionSchedule(action_dt=0.1, ensemble=True, ensemble_decay=np.log(3.0))  # weights 3:1
    s.add_chunk(obs_time=0.0, actions=chunk([0, 0, 0.1], velocity=(0, 0, 0)), arrival=0.0)
    s.add_chunk(obs_time=0.0, actions=chunk([0.04, 0, 0.1], velocity=(0, 0, 0)), arrival=0.0)
    np.testing.assert_allclose(s.sample(0.5).pos, [0.01, 0, 0.1], atol=1e-9)
    plain = ActionSchedule(action_dt=0.1)
    plain.add_chunk(obs_time=0.0, actions=chunk([0, 0, 0.1], velocity=(0, 0, 0)), arrival=0.0)
    plain.add_chunk(obs_time=0.0, actions=chunk([0.04, 0, 0.1], velocity=(0, 0, 0)), arrival=0.0)
    np.testing.assert_allclose(plain.sample(0.5).pos, [0.04, 0, 0.1], atol=1e-9)


# ---------------------------------------------------------------- runner against fakes


class FollowingRobot:
    """Kinematic robot: its state is the last command it received, stamped with host time."""

    def __init__(self):
        self._cmd = PoseCommand(np.array([0.0, 0.0, 0.1]), np.zeros(3), 0.03)
        self.commands: list[PoseCommand] = []
        self.stopped = threading.Event()

    def get_state(self) -> RobotState:
        c = self._cmd
        return RobotState(time.monotonic(), c.pos.copy(), c.rotvec.copy(), c.gripper_width)

    def command(self, cmd: PoseCommand) -> None:
        self._cmd = cmd
        self.commands.append(cmd)

    def stop(self) -> None:
        self.stopped.set()


class FakeCamera:
    """Pushes frames into a FrameBuffer at `fps` until `silence` is set (then goes quiet)."""

    def __init__(self, key, fps=30.0, silence=None):
        self.buffer = FrameBuffer(key, nominal_fps=fps)
        self.fps = fps
        self.silence = silence or threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        next_t = time.monotonic()
        while not self._stop.wait(max(0.0, next_t - time.monotonic())):
            next_t += 1.0 / self.fps  # paced on a grid, like a camera's clock
            if self.silence.is_set():
                return
            self.buffer.push(np.zeros((24, 24, 3), np.uint8))

    def __enter__(self):
        self._thread.start()
        time.sleep(0.25)  # some history for the T_o window
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        assert not self._thread.is_alive()


class SlowPolicy:
    """Takes `delay` seconds, then moves +x at 1 cm per action step from the observed pose."""

    def __init__(self, delay=0.25, make=None):
        self.delay, self.calls, self.make = delay, 0, make

    def predict_action(self, obs):
        self.calls += 1
        time.sleep(self.delay)
        start = obs[schema.EEF_POS][0, -1].numpy()
        actions = chunk(start) if self.make is None else self.make(start, self.calls)
        return actions[None]


def run(policy, duration=1.2, silence=None, **config):
    robot = FollowingRobot()
    safe = SafeRobot(robot, LIMITS)
    robot.sent_at = [safe._last_t]  # the filter's clock for each sent command (first: start)
    send = safe.command

    def recording_send(cmd, now=None, state=None):
        sent = send(cmd, now, state)
        if sent is not None:
            robot.sent_at.append(now)
        return sent

    safe.command = recording_send
    with FakeCamera(schema.CAMERA, silence=silence) as cam:
        sync = Synchronizer({schema.CAMERA: cam.buffer}, PoseBuffer(), SyncConfig(tolerance_s=0.05))
        cfg = RunnerConfig(control_hz=100.0, image_sizes={schema.CAMERA: (24, 24)}, **config)
        runner = Runner(policy, safe, sync, cfg)
        summary = runner.run(duration)
        runner._thread.join(3.0)
        assert not runner._thread.is_alive()
    return summary, robot


def test_control_keeps_ticking_while_a_slow_policy_infers():
    summary, robot = run(SlowPolicy(delay=0.3))
    assert summary["chunks"] >= 2
    assert (
        summary["control_ticks"] > 50
    )  # 1.2 s at 100 Hz, minus contention; inference took 0.3 s each
    assert summary["inference_latency_ms_median"] >= 300
    assert robot.commands[-1].pos[0] > 0.02  # it moved along +x


def test_actions_in_the_past_at_arrival_are_dropped_in_the_runner():
    summary, _ = run(SlowPolicy(delay=0.35), exec_latency_s=0.05)
    # each chunk arrives >= 0.35 s after its observation: actions at 0, .1, .2, .3 (+0.05 latency) are gone
    assert summary["dropped_actions"] >= 4 * summary["chunks"]


@pytest.mark.parametrize(
    "make",
    [
        lambda s, k: np.full((16, 10), np.nan),
        lambda s, k: chunk(s + [50.0, -50.0, 80.0], velocity=(10, 0, 0)),  # far outside, huge jump
        lambda s, k: chunk(
            s, velocity=(0, 0, -1.0), width=5.0 * (-1) ** k
        ),  # through the floor, bad width
    ],
    ids=["nan", "huge-jump", "out-of-workspace"],
)
def test_adversarial_policy_outputs_never_produce_out_of_bounds_commands(make):
    summary, robot = run(SlowPolicy(delay=0.05, make=make), duration=1.0)
    prev = np.array([0.0, 0.0, 0.1])
    assert len(robot.sent_at) == len(robot.commands) + 1
    for c, t0, t1 in zip(robot.commands, robot.sent_at[:-1], robot.sent_at[1:]):
        assert np.all(np.isfinite(c.pos)) and LIMITS.contains(c.pos)
        assert np.linalg.norm(c.pos - prev) <= LIMITS.max_linear_speed * (t1 - t0) + 1e-9
        assert LIMITS.gripper_min <= c.gripper_width <= LIMITS.gripper_max
        prev = c.pos


def test_watchdog_stops_the_robot_when_the_camera_goes_silent():
    silence = threading.Event()

    def make(start, calls):
        if calls == 4:  # warm-up + 3 chunks, then the camera dies
            silence.set()
        return chunk(start)

    summary, robot = run(SlowPolicy(delay=0.05, make=make), duration=3.0, silence=silence)
    assert robot.stopped.is_set()
    assert "camera camera0_rgb late" in summary["stop_reason"]
    assert summary["duration_s"] < 2.0


def test_watchdog_stops_the_robot_when_the_policy_hangs():
    release = threading.Event()

    class Hanging:
        calls = 0

        def predict_action(self, obs):
            self.calls += 1
            if self.calls > 2:  # warm-up and one chunk, then it hangs
                release.wait(5.0)
            return chunk(np.zeros(3) + [0, 0, 0.1])[None]

    try:
        t0 = time.monotonic()
        robot = FollowingRobot()
        safe = SafeRobot(robot, LIMITS)
        with FakeCamera(schema.CAMERA) as cam:
            sync = Synchronizer({schema.CAMERA: cam.buffer}, PoseBuffer())
            runner = Runner(
                Hanging(), safe, sync, RunnerConfig(image_sizes={schema.CAMERA: (24, 24)})
            )
            summary = runner.run(3.0)
            assert "policy late" in summary["stop_reason"]
            assert robot.stopped.is_set() and time.monotonic() - t0 < 3.0
    finally:
        release.set()
        runner._thread.join(3.0)
    assert not runner._thread.is_alive()


def test_a_policy_that_only_outputs_nan_is_stopped_by_the_watchdog():
    summary, robot = run(
        SlowPolicy(delay=0.05, make=lambda s, k: np.full((16, 10), np.nan)), duration=3.0
    )
    assert summary["rejected_chunks"] >= 3 and summary["chunks"] == 0
    assert "policy late" in summary["stop_reason"] and robot.stopped.is_set()
    assert all(np.all(np.isfinite(c.pos)) for c in robot.commands)


def test_an_exception_in_the_control_loop_stops_the_robot_first():
    class DyingRobot(FollowingRobot):
        calls = 0

        def get_state(self):
            self.calls += 1
            if self.calls > 40:
                raise KeyboardInterrupt
            return super().get_state()

    robot = DyingRobot()
    safe = SafeRobot(robot, LIMITS)
    with FakeCamera(schema.CAMERA) as cam:
        sync = Synchronizer({schema.CAMERA: cam.buffer}, PoseBuffer())
        runner = Runner(
            SlowPolicy(0.01), safe, sync, RunnerConfig(image_sizes={schema.CAMERA: (24, 24)})
        )
        with pytest.raises(KeyboardInterrupt):
            runner.run(5.0)
        runner._thread.join(3.0)
    assert robot.stopped.is_set() and "KeyboardInterrupt" in safe.report.stopped
    assert not runner._thread.is_alive()


def test_switching_chunks_keeps_the_sampled_target_continuous_with_exec_latency():
    s = ActionSchedule(action_dt=0.1, exec_latency_s=0.08)
    s.add_chunk(obs_time=0.0, actions=chunk([0, 0, 0.1]), arrival=0.0)
    before = s.sample(0.5 + 0.08).pos  # what the control loop sends just before the new chunk
    s.add_chunk(obs_time=0.4, actions=chunk([0.2, 0, 0.1]), arrival=0.5)
    np.testing.assert_allclose(s.sample(0.5 + 0.08).pos, before, atol=1e-4)


def test_a_chunk_that_arrives_after_its_last_action_counts_as_late():
    # 16 actions 20 ms apart span 0.3 s; inference takes 0.4 s: every chunk is entirely past
    summary, robot = run(SlowPolicy(delay=0.4), duration=1.5, action_dt=0.02)
    assert summary["late_chunks"] >= 1 and summary["late_chunks"] == summary["chunks"]
    assert summary["dropped_actions"] == 16 * summary["chunks"]
    assert robot.commands[-1].pos[0] > 0.0  # still heads for each chunk's last action
