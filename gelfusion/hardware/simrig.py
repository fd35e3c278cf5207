"""The simulated rig: the MuJoCo GelSight gripper behind the same interfaces as hardware.

A world thread steps the env in real time at `world_hz` with the newest commanded target and
publishes, like devices would, the three camera images into `FrameBuffer`s and the end-effector
state with host monotonic timestamps. `SimRobot` implements the `Robot` protocol on it. The
runner, recorder and safety layer cannot tell it from a real rig, which is the point: `gelfusion
deploy --rig sim` exercises the hardware code path.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from gelfusion import schema
from gelfusion.errors import HardwareError, SimError
from gelfusion.geometry import axis_angle_to_matrix, matrix_to_rot6d
from gelfusion.hardware.camera import FrameBuffer
from gelfusion.hardware.robot import PoseCommand, RobotState
from gelfusion.sim.contract import TASKS


@dataclass
class SimRigConfig:
    """Which simulated scene, at what image size and real-time rates."""

    task: str = "wipe"  # a registered task (gelfusion.sim.TASKS) or "base" (the bare gripper)
    size: str = "small"  # image sizes: "small" (96/64 px) or "paper" (224 px)
    seed: int = 0
    world_hz: float = 20.0  # physics + rendering steps per wall-clock second (cameras and state)

    def __post_init__(self):
        if self.task != "base" and self.task not in TASKS:
            raise SimError(f"sim rig: task {self.task!r} is not one of {['base', *TASKS]}")


def make_sim_env(config: SimRigConfig):
    """The env the rig steps: physics step = 1 / world_hz, no episode truncation."""
    from gelfusion.sim import GelSightGripperEnv, SimConfig, make_env

    sim = SimConfig.for_size(config.size, control_hz=config.world_hz, max_episode_steps=2**31 - 1)
    if config.task == "base":
        return GelSightGripperEnv(sim)
    return make_env(config.task, size=config.size, config=sim).unwrapped


class SimWorld:
    """Owns the env and its real-time stepping thread."""

    def __init__(self, config: SimRigConfig | None = None):
        self.config = config or SimRigConfig()
        self.env = None  # built in the world thread: a GL context is bound to its thread
        self._ready = threading.Event()
        self.cameras = {
            k: FrameBuffer(k, nominal_fps=self.config.world_hz, stale_s=2.5 / self.config.world_hz)
            for k in schema.IMAGE_KEYS
        }
        self._lock = threading.Lock()
        self._state: RobotState | None = None
        self._target: np.ndarray | None = None  # (10,) action
        self._halted = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.steps = 0
        self.step_times: list[float] = []  # wall time of each env.step

    def _publish(self, obs: dict, info: dict) -> None:
        t = time.monotonic()
        for k, buf in self.cameras.items():
            buf.push(obs[k], t)
        force = 0.5 * (
            float(info.get("gel_left_force", 0.0)) + float(info.get("gel_right_force", 0.0))
        )
        state = RobotState(
            t,
            obs[schema.EEF_POS].astype(np.float64),
            obs[schema.EEF_ROT].astype(np.float64),
            float(obs[schema.GRIPPER][0]),
            force,
        )
        with self._lock:
            self._state = state
            if self._target is None:
                self._target = self._hold_action(state)

    @staticmethod
    def _hold_action(state: RobotState) -> np.ndarray:
        R = axis_angle_to_matrix(state.rotvec)
        return np.r_[state.pos, matrix_to_rot6d(R), state.gripper_width]

    def start(self, timeout: float = 60.0) -> SimWorld:
        """Build and reset the env in the world thread; returns once the first frame is out."""
        # Importing torchvision while another thread renders through EGL segfaults here (seen
        # with torch 2.14 / mujoco 4.0.1); the runner's observation transforms need it, so load
        # it before the world thread starts.
        import torchvision  # noqa: F401

        self._thread = threading.Thread(target=self._run, name="sim-world", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) and self.error is None:
            self.error = TimeoutError(f"no first frame within {timeout} s")
        if self.error is not None:
            self.close()
            if isinstance(self.error, SimError | HardwareError):
                raise self.error
            raise HardwareError(f"sim world failed to start: {self.error}")
        return self

    def _run(self) -> None:
        period = 1.0 / self.config.world_hz
        try:
            self.env = make_sim_env(self.config)
            obs, info = self.env.reset(seed=self.config.seed)
            self._publish(obs, info)
            self._ready.set()
            next_t = time.monotonic() + period
            while not self._stop.is_set():
                delay = next_t - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
                next_t = max(next_t + period, time.monotonic())  # late: do not try to catch up
                with self._lock:
                    action = self._target.copy()
                t0 = time.monotonic()
                obs, _, _, _, info = self.env.step(action)
                self.step_times.append(time.monotonic() - t0)
                self.steps += 1
                self._publish(obs, info)
        except BaseException as e:  # the robot reads this as a dead controller
            self.error = e
        finally:
            if self.env is not None:
                self.env.close()  # in this thread, where its GL context lives

    def state(self) -> RobotState:
        if self.error is not None:
            raise HardwareError(f"sim world stopped: {self.error}")
        with self._lock:
            return self._state

    def set_target(self, cmd: PoseCommand) -> None:
        action = np.r_[
            cmd.pos, matrix_to_rot6d(axis_angle_to_matrix(cmd.rotvec)), cmd.gripper_width
        ]
        with self._lock:
            if not self._halted:
                self._target = action

    def halt(self) -> None:
        """Hold the measured pose from now on (what a controller's stop does)."""
        with self._lock:
            self._halted = True
            if self._state is not None:
                self._target = self._hold_action(self._state)

    def close(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise HardwareError(f"sim world thread did not stop within {timeout} s")

    def step_rate(self) -> float:
        """Achieved world steps per second over the run (real-time target: world_hz)."""
        frames = self.cameras[schema.CAMERA].frames()
        if len(frames) < 2:
            return 0.0
        return (len(frames) - 1) / (frames[-1].timestamp - frames[0].timestamp)


class SimRobot:
    """`Robot` on the simulated gripper: the pose target goes to the env's mocap, width to its
    finger actuator; state is the TCP pose the env measures and, as gripper force, the mean pad
    normal force. The commanded grip force is not applied: the sim's finger actuator has its
    own fixed force range (`SimConfig.gripper_force_limit`)."""

    def __init__(self, world: SimWorld):
        self.world = world

    def get_state(self) -> RobotState:
        return self.world.state()

    def command(self, cmd: PoseCommand) -> None:
        self.world.set_target(cmd)

    def stop(self) -> None:
        self.world.halt()
