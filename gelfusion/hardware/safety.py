"""Safety enforced outside the policy: every command to the robot passes through `SafeRobot`.

Limits: a workspace box, maximum linear and angular end-effector speed, gripper width and force
ranges; non-finite commands are rejected (the robot holds its last safe target). A watchdog stops
the robot when any sensor, the robot state or the policy is late beyond a bound, and an emergency
stop latches until the runner is restarted. Commands are checked against the last *sent* target,
so a chain of individually small steps can never leave the box or exceed the speed limits.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from gelfusion.errors import ConfigError, HardwareError
from gelfusion.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from gelfusion.hardware.robot import PoseCommand, Robot, RobotState

POSITIVE_LIMITS = (
    "max_linear_speed",
    "max_angular_speed",
    "gripper_max",
    "max_gripper_force",
    "sensor_timeout_s",
    "robot_timeout_s",
    "policy_timeout_s",
    "max_command_dt_s",
)


@dataclass
class SafetyLimits:
    """Hard limits in the robot base frame (metres, seconds, radians, newtons)."""

    workspace_min: tuple[float, float, float] = (-0.5, -0.5, 0.0)
    workspace_max: tuple[float, float, float] = (0.5, 0.5, 0.6)
    max_linear_speed: float = 0.25  # m/s
    max_angular_speed: float = 1.0  # rad/s
    gripper_min: float = 0.0  # m
    gripper_max: float = 0.08  # m
    max_gripper_force: float = 20.0  # N
    sensor_timeout_s: float = 0.3  # newest frame of any camera older than this -> stop
    robot_timeout_s: float = 0.1  # newest robot state older than this -> stop
    policy_timeout_s: float = 2.0  # no new action chunk for this long -> stop
    max_command_dt_s: float = 0.1  # longest gap credited to the speed limits (see SafetyFilter)

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_min, float), np.asarray(self.workspace_max, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(np.r_[lo, hi])):
            raise ConfigError(
                f"safety: workspace_min {lo.tolist()} and workspace_max {hi.tolist()} must be "
                "three finite numbers each (x, y, z in metres)"
            )
        if not np.all(lo < hi):
            raise ConfigError(
                f"safety: workspace_min {list(lo)} must be below workspace_max {list(hi)} on x, y, z"
            )
        # Every bound must be a finite positive number: inf disables a limit, NaN makes every
        # comparison false (a NaN timeout never fires), a negative dt extrapolates past the box.
        for name in POSITIVE_LIMITS:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ConfigError(f"safety: {name}={value!r} must be a finite number > 0")
        if not (np.isfinite(self.gripper_min) and 0 <= self.gripper_min < self.gripper_max):
            raise ConfigError(
                f"safety: need 0 <= gripper_min ({self.gripper_min}) < gripper_max ({self.gripper_max})"
            )

    def contains(self, pos: np.ndarray, eps: float = 1e-9) -> bool:
        return bool(
            np.all(pos >= np.asarray(self.workspace_min) - eps)
            and np.all(pos <= np.asarray(self.workspace_max) + eps)
        )


@dataclass
class SafetyReport:
    """What the filter did, for the deploy summary."""

    commands: int = 0
    rejected: Counter = field(default_factory=Counter)  # reason -> count (command not sent)
    clipped: Counter = field(default_factory=Counter)  # limit -> count (command modified)
    stopped: str = ""  # why the robot was stopped ("" while running)


class SafetyFilter:
    """Clamp one pose command to the limits, relative to the previous safe command."""

    def __init__(self, limits: SafetyLimits):
        self.limits = limits

    def apply(
        self,
        cmd: PoseCommand,
        last: PoseCommand,
        dt: float,
        report: SafetyReport,
        state: RobotState | None = None,
    ) -> PoseCommand | None:
        """The clamped command, or None when it must not be sent (non-finite values).

        `state`, when given, adds the measured-force rule: above the force limit the gripper may
        open but not close further.
        """
        L = self.limits
        values = np.concatenate([cmd.pos, cmd.rotvec, [cmd.gripper_width, cmd.gripper_force]])
        if not np.all(np.isfinite(values)):
            report.rejected["non-finite"] += 1
            return None
        # A pause (warm-up, a stalled loop) must not license one long jump: the step allowed
        # after any gap is at most what max_command_dt_s of motion at the speed limits covers.
        dt = min(max(dt, 1e-4), L.max_command_dt_s)
        pos = np.clip(cmd.pos, L.workspace_min, L.workspace_max)
        if not np.allclose(pos, cmd.pos):
            report.clipped["workspace"] += 1
        step = pos - last.pos
        max_step = L.max_linear_speed * dt
        dist = float(np.linalg.norm(step))
        if dist > max_step:
            pos = last.pos + step * (max_step / dist)  # stays in the box: both ends are inside
            report.clipped["linear speed"] += 1
        rotvec = np.asarray(cmd.rotvec, float)
        with np.errstate(all="ignore"):  # a huge rotation vector overflows: refused below
            turn = float(np.linalg.norm(rotvec))
            if np.isfinite(turn) and turn > np.pi:  # the same rotation, with an angle in [0, pi]
                rotvec = matrix_to_axis_angle(axis_angle_to_matrix(rotvec))
            R_last = axis_angle_to_matrix(last.rotvec)
            delta = matrix_to_axis_angle(R_last.T @ axis_angle_to_matrix(rotvec))
            angle = float(np.linalg.norm(delta))
        if not (np.isfinite(turn) and np.isfinite(angle) and np.all(np.isfinite(rotvec))):
            report.rejected["non-finite"] += 1
            return None
        max_angle = L.max_angular_speed * dt
        if angle > max_angle:
            rotvec = matrix_to_axis_angle(
                R_last @ axis_angle_to_matrix(delta * (max_angle / angle))
            )
            report.clipped["angular speed"] += 1
        width = float(np.clip(cmd.gripper_width, L.gripper_min, L.gripper_max))
        if width != cmd.gripper_width:
            report.clipped["gripper width"] += 1
        if state is not None and state.gripper_force > L.max_gripper_force:
            hold = min(state.gripper_width, last.gripper_width)
            if width < hold:  # squeezing too hard: allow opening only
                width = float(np.clip(hold, L.gripper_min, L.gripper_max))
                report.clipped["gripper force"] += 1
        force = float(np.clip(cmd.gripper_force, 0.0, L.max_gripper_force))
        if force != cmd.gripper_force:
            report.clipped["gripper force"] += 1
        # Rounding of the speed step must not leave the box by an ulp; finite inputs so large that
        # the rotation arithmetic overflows are refused like non-finite ones.
        pos = np.clip(pos, L.workspace_min, L.workspace_max)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rotvec))):
            report.rejected["non-finite"] += 1
            return None
        return PoseCommand(pos, np.asarray(rotvec, float), width, force)


class SafeRobot:
    """The only path from the runner to a `Robot`: filters, watchdog, emergency stop.

    After `stop(reason)` (watchdog, e-stop, operator) every further command is refused until a
    new SafeRobot is built: restarting motion is a human decision.
    """

    def __init__(self, robot: Robot, limits: SafetyLimits):
        self.robot = robot
        self.limits = limits
        self.filter = SafetyFilter(limits)
        self.report = SafetyReport()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        state = robot.get_state()
        if not limits.contains(state.pos):
            raise HardwareError(
                f"robot at {np.round(state.pos, 3).tolist()} is outside the workspace box "
                f"{list(limits.workspace_min)}..{list(limits.workspace_max)}; move it inside first"
            )
        self._last = PoseCommand(
            state.pos.copy(),
            state.rotvec.copy(),
            float(np.clip(state.gripper_width, limits.gripper_min, limits.gripper_max)),
            0.0,
        )
        self._last_t = time.monotonic()

    @property
    def stopped(self) -> bool:
        return self._estop.is_set()

    @property
    def last_command(self) -> PoseCommand:
        return self._last

    def get_state(self) -> RobotState:
        return self.robot.get_state()

    def command(
        self, cmd: PoseCommand, now: float | None = None, state: RobotState | None = None
    ) -> PoseCommand | None:
        """Send the filtered command; returns what was sent (None when refused)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._estop.is_set():
                self.report.rejected["stopped"] += 1
                return None
            safe = self.filter.apply(cmd, self._last, now - self._last_t, self.report, state)
            if safe is None:
                return None
            self.robot.command(safe)
            self._last, self._last_t = safe, now
            self.report.commands += 1
            return safe

    def stop(self, reason: str) -> None:
        """Emergency stop: latch, and tell the robot to halt (idempotent)."""
        with self._lock:
            if not self._estop.is_set():
                self._estop.set()
                self.report.stopped = reason
                self.robot.stop()


class Watchdog:
    """Tracks the newest time of each source; reports those later than their bound."""

    def __init__(self, bounds: dict[str, float], start: float | None = None):
        self.bounds = dict(bounds)
        start = time.monotonic() if start is None else start
        self._last: dict[str, float] = dict.fromkeys(bounds, start)  # silent sources go late too

    def feed(self, source: str, t: float) -> None:
        self._last[source] = t

    def late(self, now: float) -> list[str]:
        out = []
        for source, bound in self.bounds.items():
            t = self._last[source]
            if now - t > bound:
                out.append(
                    f"{source} late by {(now - t) * 1e3:.0f} ms (bound {bound * 1e3:.0f} ms)"
                )
        return out
