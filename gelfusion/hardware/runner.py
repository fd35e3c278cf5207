"""The real-time loop: synchronised observation window -> policy (own thread) -> schedule -> robot.

Control never waits for the policy: the control loop ticks at `control_hz`, feeds the robot
state into the synchroniser, checks the watchdog, samples the action schedule at
now + exec_latency and sends the safety-filtered target. The inference thread repeatedly takes
the newest valid window of T_o observations (spaced obs_dt apart, aligned to main-camera
frames), runs `predict_action`, and hands the chunk, time-stamped from its observation time, to
the schedule. Works with any object that has `predict_action(obs) -> (B, H, 10)`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from gelfusion import schema
from gelfusion.errors import ConfigError, HardwareError
from gelfusion.hardware.robot import PoseCommand
from gelfusion.hardware.safety import SafeRobot, Watchdog
from gelfusion.hardware.schedule import ActionSchedule
from gelfusion.hardware.sync import PoseSample, SyncedObservation, Synchronizer


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and bool(np.isfinite(value))


def _call_within(fn, arg, timeout_s: float):
    """fn(arg) on a helper thread; a call still running after timeout_s is a HardwareError (the
    thread is left behind, as a hung native call cannot be interrupted), its exception is raised."""
    result: dict[str, Any] = {}

    def target():
        try:
            result["value"] = fn(arg)
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            result["error"] = e

    thread = threading.Thread(target=target, name="warm-up inference", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise HardwareError(f"warm-up: predict_action did not return within {timeout_s:g} s")
    if "error" in result:
        raise result["error"]
    return result.get("value")


class PolicyLike(Protocol):
    """Anything that maps a batched observation dict to (B, H, 10) absolute actions."""

    def predict_action(self, obs: dict[str, Any]) -> Any: ...


@dataclass
class RunnerConfig:
    """Timing of the loop and the policy's observation format; timing defaults follow the paper's
    rig (100 Hz arm, 10 Hz actions, T_o = 2)."""

    control_hz: float = 100.0  # robot command rate
    action_dt: float = 0.1  # time between consecutive actions of a chunk (dataset rate)
    obs_dt: float = 0.1  # time between the T_o observation frames given to the policy
    n_obs_steps: int = 2  # T_o (wrist camera, proprioception)
    tactile_obs_steps: int = 2  # T_t (GelSight frames)
    image_sizes: dict[str, tuple[int, int]] = field(default_factory=dict)  # key -> policy (H, W)
    lowdim_keys: tuple[str, ...] = schema.PROPRIO_KEYS
    crop_ratio: float = 0.95  # centre crop as in evaluation (the dataset's eval-mode transform)
    exec_latency_s: float = 0.0  # command-to-motion latency of the robot (UMI action_exec_latency)
    ensemble: bool = False  # ACT temporal ensembling across overlapping chunks
    ensemble_decay: float = 0.1
    inference_period_s: float = 0.0  # minimum time between inference starts (0: back to back)
    gripper_force: float = 10.0  # grip force limit sent with every command (N), clamped by safety
    warmup_timeout_s: float = 60.0  # the first predict_action (imports, compilation) may take this

    def __post_init__(self):
        for name in ("control_hz", "action_dt", "obs_dt", "warmup_timeout_s"):
            value = getattr(self, name)
            if not (_finite(value) and value > 0):
                raise ConfigError(f"runner: {name}={value!r} must be a finite number > 0")
        for name in ("exec_latency_s", "inference_period_s", "gripper_force"):
            value = getattr(self, name)
            if not (_finite(value) and value >= 0):
                raise ConfigError(f"runner: {name}={value!r} must be a finite number >= 0")
        if not (_finite(self.ensemble_decay) and self.ensemble_decay >= 0):
            raise ConfigError(
                f"runner: ensemble_decay={self.ensemble_decay!r} must be a finite number >= 0"
            )
        if not (_finite(self.crop_ratio) and 0 < self.crop_ratio <= 1):
            raise ConfigError(f"runner: crop_ratio={self.crop_ratio!r} must be in (0, 1]")
        if self.n_obs_steps < 1 or self.tactile_obs_steps < 1:
            raise ConfigError(
                f"runner: n_obs_steps={self.n_obs_steps}, tactile_obs_steps="
                f"{self.tactile_obs_steps} must be >= 1"
            )

    @property
    def horizon(self) -> int:
        tactile = any(k in schema.TACTILE_KEYS for k in self.image_sizes)
        return max(self.n_obs_steps, self.tactile_obs_steps if tactile else 1)

    def with_policy(self, policy: Any, crop_ratio: float | None = None) -> RunnerConfig:
        """This config with the observation format a GelFusionPolicy expects (its shapes)."""
        shapes = policy.expected_shapes()  # key -> (T, 3, H, W) or (T, d)
        images = {k: tuple(v[2:]) for k, v in shapes.items() if k in schema.IMAGE_KEYS}
        tactile = [v[0] for k, v in shapes.items() if k in schema.TACTILE_KEYS]
        return replace(
            self,
            n_obs_steps=shapes[schema.CAMERA][0],
            tactile_obs_steps=tactile[0] if tactile else shapes[schema.CAMERA][0],
            image_sizes=images,
            lowdim_keys=tuple(k for k in shapes if k not in schema.IMAGE_KEYS),
            crop_ratio=self.crop_ratio if crop_ratio is None else crop_ratio,
        )


def to_policy_batch(window: list[dict[str, np.ndarray]], config: RunnerConfig) -> dict:
    """Raw synced observations (oldest first, obs_dt apart) -> the policy's batch (1, T, ...).

    The dataset's evaluation-mode pipeline (`gelfusion.data.transforms.stack_observations`), so
    the policy sees the same pixels as in training.
    """
    from gelfusion.data.transforms import stack_observations

    return stack_observations(
        window,
        config.image_sizes,
        config.lowdim_keys,
        n_obs_steps=config.n_obs_steps,
        tactile_obs_steps=config.tactile_obs_steps,
        obs_stride=1,  # the window is already spaced obs_dt apart
        crop_ratio=config.crop_ratio,
    )


@dataclass
class RunnerReport:
    """Measured loop behaviour (durations in seconds)."""

    duration_s: float = 0.0
    ticks: int = 0
    missed_deadlines: int = 0  # ticks that started later than one period after their deadline
    loop_periods: list[float] = field(default_factory=list)
    inference_latency: list[float] = field(default_factory=list)  # predict_action wall time
    obs_to_arrival: list[float] = field(default_factory=list)  # observation time -> chunk ready
    invalid_window_polls: int = 0  # 5 ms polls that found no valid synchronised window
    commands_sent: int = 0
    stop_reason: str = ""
    warmup_s: float = 0.0  # the first (untimed by the watchdog) predict_action call

    def summary(self, schedule: ActionSchedule, safe: SafeRobot) -> dict[str, Any]:
        med = lambda xs: float(np.median(xs)) if xs else float("nan")  # noqa: E731
        p90 = lambda xs: float(np.percentile(xs, 90)) if xs else float("nan")  # noqa: E731
        rate = 1.0 / med(self.loop_periods) if self.loop_periods else 0.0
        return {
            "duration_s": round(self.duration_s, 2),
            "control_ticks": self.ticks,
            "loop_rate_hz_median": round(rate, 1),
            "missed_deadlines": self.missed_deadlines,
            "inference_latency_ms_median": round(med(self.inference_latency) * 1e3, 1),
            "inference_latency_ms_p90": round(p90(self.inference_latency) * 1e3, 1),
            "obs_to_action_ms_median": round(med(self.obs_to_arrival) * 1e3, 1),
            "chunks": schedule.stats.chunks,
            "late_chunks": schedule.stats.late_chunks,
            "dropped_actions": schedule.stats.dropped_actions,
            "rejected_chunks": schedule.stats.rejected_chunks,
            "invalid_window_polls": self.invalid_window_polls,
            "commands_sent": safe.report.commands,
            "commands_rejected": dict(safe.report.rejected),
            "commands_clipped": dict(safe.report.clipped),
            "warmup_inference_s": round(self.warmup_s, 2),
            "stop_reason": self.stop_reason or safe.report.stopped,
        }


class Runner:
    """Runs a policy on a robot rig for a fixed duration, safely; see the module docstring."""

    def __init__(
        self, policy: PolicyLike, robot: SafeRobot, sync: Synchronizer, config: RunnerConfig
    ):
        if sync.robot is None:
            raise ConfigError("runner: the synchroniser needs a robot PoseBuffer")
        if schema.CAMERA not in config.image_sizes:
            raise ConfigError(
                "runner: image_sizes has no wrist camera size; build the config with "
                "RunnerConfig.with_policy(policy) or set image_sizes"
            )
        self.policy, self.robot, self.sync, self.config = policy, robot, sync, config
        self.schedule = ActionSchedule(
            config.action_dt, config.exec_latency_s, config.ensemble, config.ensemble_decay
        )
        self.report = RunnerReport()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._policy_error: BaseException | None = None

    def observation_window(self) -> list[SyncedObservation] | str:
        """The newest T frames spaced obs_dt apart (aligned to main frames), or why there are none."""
        horizon = self.config.horizon
        last = self.sync.latest()
        if not last.valid:
            return last.reason
        window = [last]
        for k in range(1, horizon):
            target = last.timestamp - k * self.config.obs_dt
            obs = self.sync.nearest_main(target)
            if not obs.valid:
                return obs.reason
            if abs(obs.timestamp - target) > self.sync.config.tolerance_s:
                return f"main camera history has no frame near t-{k * self.config.obs_dt:.2f} s"
            window.append(obs)
        return window[::-1]

    def _push_robot_state(self):
        state = self.robot.get_state()
        self.sync.robot.push(
            PoseSample(state.timestamp, state.pos, state.rotvec, state.gripper_width)
        )
        return state

    def warmup(self, timeout_s: float = 10.0) -> None:
        """Before any motion: wait for a valid observation window and run the policy once on it
        (first calls pay for imports, allocation, compilation), so the watchdog times steady state."""
        deadline = time.monotonic() + timeout_s
        while True:
            self._push_robot_state()
            window = self.observation_window()
            if not isinstance(window, str):
                break
            if time.monotonic() > deadline:
                raise HardwareError(f"no valid observation within {timeout_s:.0f} s: {window}")
            time.sleep(1.0 / self.config.control_hz)
        batch = to_policy_batch([w.data for w in window], self.config)
        t0 = time.monotonic()
        _call_within(self.policy.predict_action, batch, self.config.warmup_timeout_s)
        self.report.warmup_s = time.monotonic() - t0

    def _infer_loop(self) -> None:
        cfg = self.config
        last_obs_time = None
        try:
            while not self._stop.is_set():
                started = time.monotonic()
                window = self.observation_window()
                if isinstance(window, str):
                    self.report.invalid_window_polls += 1
                    self._stop.wait(0.005)
                    continue
                if window[-1].timestamp == last_obs_time:  # no new main frame since last chunk
                    self._stop.wait(0.002)
                    continue
                last_obs_time = window[-1].timestamp
                batch = to_policy_batch([w.data for w in window], cfg)
                t_predict = time.monotonic()
                out = self.policy.predict_action(batch)
                arrival = time.monotonic()
                if hasattr(out, "detach"):
                    out = out.detach().float().cpu().numpy()
                actions = np.asarray(out, dtype=np.float64)
                if (
                    actions.ndim != 3
                    or actions.shape[0] < 1
                    or actions.shape[2] != schema.ACTION_DIM
                ):
                    raise ConfigError(
                        f"policy returned actions of shape {actions.shape}, expected (B, H, 10)"
                    )
                self.report.inference_latency.append(arrival - t_predict)
                self.report.obs_to_arrival.append(arrival - window[-1].timestamp)
                if self.schedule.add_chunk(window[-1].timestamp, actions[0], arrival) > 0:
                    self._last_chunk = arrival  # a rejected (NaN/inf) chunk is not a sign of life
                rest = cfg.inference_period_s - (time.monotonic() - started)
                if rest > 0:
                    self._stop.wait(rest)
        except BaseException as e:  # surface in the control thread; the robot is stopped there
            self._policy_error = e

    def run(
        self, duration_s: float, watchdog_bounds: dict[str, float] | None = None
    ) -> dict[str, Any]:
        """Run for duration_s seconds (or until stopped); returns the summary dict.

        Any exception in the loop (Ctrl-C included) stops the robot first. A normal end leaves
        the robot holding its last target; `SafeRobot.stop` halts it.
        """
        cfg, lim = self.config, self.robot.limits
        bounds = {f"camera {k}": lim.sensor_timeout_s for k in self.sync.cameras}
        bounds |= {"robot state": lim.robot_timeout_s, "policy": lim.policy_timeout_s}
        bounds |= watchdog_bounds or {}
        period = 1.0 / cfg.control_hz
        start = time.monotonic()
        try:  # from the first policy call on, any failure stops the robot before it propagates
            reset = getattr(self.policy, "reset", None)
            if callable(reset):
                reset()
            self.schedule.set_hold(self.robot.last_command)
            self.warmup()
            start = time.monotonic()
            watchdog = Watchdog(bounds, start)
            self._last_chunk = start
            self._thread = threading.Thread(target=self._infer_loop, name="inference", daemon=True)
            self._thread.start()
            deadline, prev = start, None
            while not self._stop.is_set():
                now = time.monotonic()
                if now - start >= duration_s:
                    break
                if prev is not None:
                    self.report.loop_periods.append(now - prev)
                prev = now
                self._tick(now, watchdog)
                self.report.ticks += 1
                deadline += period
                after = time.monotonic()
                if after > deadline:  # this tick overran into the next one's slot
                    self.report.missed_deadlines += 1
                    if after > deadline + period:  # far behind: do not try to catch up
                        deadline = after
                else:
                    time.sleep(deadline - after)
        except BaseException as e:  # Ctrl-C, a dead robot or sensor: halt before anything else
            self.robot.stop(f"control loop: {type(e).__name__}: {e}")
            raise
        finally:
            self._stop.set()
            if self._thread is not None:
                self._thread.join(timeout=lim.policy_timeout_s)
                if self._thread.is_alive():  # stuck in predict_action: the robot must not wait
                    self.robot.stop(
                        "inference did not return within policy_timeout_s after the run"
                    )
            self.report.duration_s = time.monotonic() - start
        if self._policy_error is not None:
            self.robot.stop(f"policy error: {self._policy_error}")
            self.report.stop_reason = self.robot.report.stopped
            if isinstance(self._policy_error, ConfigError):
                raise self._policy_error
        return self.report.summary(self.schedule, self.robot)

    def _tick(self, now: float, watchdog: Watchdog) -> None:
        state = self._push_robot_state()
        watchdog.feed("robot state", state.timestamp)
        for key, buf in self.sync.cameras.items():
            t = buf.newest_time()
            if t is not None:
                watchdog.feed(f"camera {key}", t)
        watchdog.feed("policy", self._last_chunk)
        if self._policy_error is not None:
            self.robot.stop(f"policy error: {self._policy_error}")
        late = watchdog.late(now)
        if late:
            self.robot.stop("watchdog: " + "; ".join(late))
        if self.robot.stopped:
            self.report.stop_reason = self.robot.report.stopped
            self._stop.set()
            return
        target = self.schedule.sample(now + self.config.exec_latency_s)
        if target is not None:
            cmd = PoseCommand(
                target.pos, target.rotvec, target.gripper_width, self.config.gripper_force
            )
            self.robot.command(cmd, now, state)
