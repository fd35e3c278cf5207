"""Teleoperated recording into an EpisodeStore: start / stop / discard from a pluggable input.

While an episode is being recorded, the synchronised observation at each dataset step (main-
camera frames `1 / rate_hz` apart) is kept in memory; `stop` appends the whole episode with the
store's atomic `append_episode`, so a crash loses at most the episode in progress. Actions follow
UMI: the end-effector pose + gripper width at each step (10-D absolute), so the dataset's action
window starting at step t is the trajectory the operator actually drove.
"""

from __future__ import annotations

import enum
import os
import select
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gelfusion import schema
from gelfusion.errors import HardwareError
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.hardware.robot import Robot
from gelfusion.hardware.sync import PoseSample, SyncedObservation, Synchronizer


class Command(enum.Enum):
    START = "start"
    STOP = "stop"  # end the episode and save it
    DISCARD = "discard"  # end the episode and throw it away
    QUIT = "quit"


class InputDevice(Protocol):
    """Where operator commands come from; `poll` never blocks."""

    def poll(self) -> list[Command]: ...

    def close(self) -> None: ...


class ScriptedInput:
    """Commands at fixed times after the first poll (tests, unattended replays)."""

    def __init__(
        self, events: list[tuple[float, Command]], clock: Callable[[], float] = time.monotonic
    ):
        self.events = sorted(events, key=lambda e: e[0])
        self.clock = clock
        self._t0: float | None = None

    def poll(self) -> list[Command]:
        now = self.clock()
        if self._t0 is None:
            self._t0 = now
        due = [c for t, c in self.events if self._t0 + t <= now]
        self.events = [(t, c) for t, c in self.events if self._t0 + t > now]
        return due

    def close(self) -> None:
        pass


class KeyboardInput:
    """Single key presses on a terminal (or any readable fd): s start, e end+save, d discard, q quit."""

    KEYS = {"s": Command.START, "e": Command.STOP, "d": Command.DISCARD, "q": Command.QUIT}

    def __init__(self, fd: int | None = None):
        self.fd = sys.stdin.fileno() if fd is None else fd
        self._saved = None
        if os.isatty(self.fd):  # keys arrive without Enter, and are not echoed
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        elif fd is None:
            raise HardwareError("keyboard input needs a terminal on stdin (or use --input gamepad)")

    def poll(self) -> list[Command]:
        out = []
        while select.select([self.fd], [], [], 0)[0]:
            data = os.read(self.fd, 64)
            if not data:
                break
            out += [self.KEYS[ch] for ch in data.decode(errors="ignore").lower() if ch in self.KEYS]
        return out

    def close(self) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None


class GamepadInput:
    """Button presses from the Linux joystick API (`/dev/input/js*`, 8-byte `js_event`s)."""

    EVENT = struct.Struct("<IhBB")  # time (ms), value, type, number
    BUTTON, INIT = 0x01, 0x80
    DEFAULT_BUTTONS = {
        0: Command.START,
        1: Command.STOP,
        2: Command.DISCARD,
        3: Command.QUIT,
    }  # A B X Y

    def __init__(self, path: str = "/dev/input/js0", buttons: dict[int, Command] | None = None):
        try:
            self.fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as e:
            raise HardwareError(f"cannot open gamepad {path}: {e.strerror}") from None
        self.buttons = buttons or self.DEFAULT_BUTTONS
        self._pending = b""

    def poll(self) -> list[Command]:
        out = []
        while True:
            try:
                data = os.read(self.fd, 64 * self.EVENT.size)
            except BlockingIOError:
                break
            if not data:
                break
            self._pending += data
        n = len(self._pending) // self.EVENT.size * self.EVENT.size
        for _, value, kind, number in self.EVENT.iter_unpack(self._pending[:n]):
            if kind == self.BUTTON and value == 1 and number in self.buttons:  # press, not init
                out.append(self.buttons[number])
        self._pending = self._pending[n:]
        return out

    def close(self) -> None:
        os.close(self.fd)


@dataclass
class RecordReport:
    saved: list[int] = field(default_factory=list)  # episode lengths written
    discarded: list[str] = field(default_factory=list)  # why each discarded episode was dropped
    invalid_steps: int = 0


class Recorder:
    """Polls input, robot state and cameras; writes finished episodes into `store`."""

    def __init__(
        self,
        sync: Synchronizer,
        store,
        robot: Robot,
        input_device: InputDevice,
        rate_hz: float = 10.0,
        meta: dict | None = None,
        max_invalid_fraction: float = 0.05,
        log: Callable[[str], None] = print,
    ):
        self.sync, self.store, self.robot, self.input = sync, store, robot, input_device
        self.period = 1.0 / rate_hz
        self.meta = {"source": "teleop", **(meta or {})}
        self.max_invalid_fraction = max_invalid_fraction
        self.log = log
        self.report = RecordReport()
        self._steps: list[SyncedObservation] | None = None  # None: not recording
        self._invalid = 0
        self._last_index = -1
        self._next_t = 0.0

    @property
    def recording(self) -> bool:
        return self._steps is not None

    def run(
        self,
        poll_hz: float = 100.0,
        max_episodes: int | None = None,
        timeout_s: float | None = None,
    ):
        """Record until QUIT, `max_episodes` saved, or `timeout_s`; an open episode is discarded."""
        t_end = None if timeout_s is None else time.monotonic() + timeout_s
        try:
            while t_end is None or time.monotonic() < t_end:
                if not self.step():
                    break
                if max_episodes is not None and len(self.report.saved) >= max_episodes:
                    break
                time.sleep(1.0 / poll_hz)
        finally:
            if self.recording:
                self._discard("recording ended before the episode was stopped")
        return self.report

    def step(self) -> bool:
        """One poll: robot state, operator commands, new dataset steps. False on QUIT."""
        s = self.robot.get_state()
        self.sync.robot.push(PoseSample(s.timestamp, s.pos, s.rotvec, s.gripper_width))
        for cmd in self.input.poll():
            if cmd is Command.QUIT:
                return False
            if cmd is Command.START and not self.recording:
                self._steps, self._invalid = [], 0
                self._next_t = -np.inf
                self._last_index = max((i for _, i in self.sync.main_times()), default=-1)
                self.log(f"recording episode {self.store.n_episodes}")
            elif cmd is Command.STOP and self.recording:
                self._save()
            elif cmd is Command.DISCARD and self.recording:
                self._discard("discarded by the operator")
        if self.recording:
            self._collect()
        return True

    def _collect(self) -> None:
        """Assemble each new main frame due on the dataset-rate grid once the robot state covers it."""
        fps = self.sync.cameras[self.sync.main].nominal_fps
        early = 0.5 / fps if fps else 0.0  # a frame half a camera period early is on time
        newest = self.sync.robot.latest()
        robot_t = -np.inf if newest is None else newest.timestamp - self.sync.config.robot_latency_s
        for t, index in self.sync.main_times():
            if index <= self._last_index or t < self._next_t - early:
                continue
            if t > robot_t and time.monotonic() - t < self.sync.config.tolerance_s:
                break  # the robot state for this frame has not arrived yet
            self._last_index = index
            on_grid = t - self._next_t < 0.5 * self.period  # else: a gap, restart the grid here
            self._next_t = (self._next_t if on_grid else t) + self.period
            obs = self.sync.at_index(index)
            if obs.valid:
                self._steps.append(obs)
            else:
                self._invalid += 1
                self.report.invalid_steps += 1

    def _discard(self, why: str) -> None:
        self.report.discarded.append(why)
        self.log(f"episode not saved: {why}")
        self._steps = None

    def _save(self) -> None:
        steps, invalid = self._steps, self._invalid
        self._steps = None
        total = len(steps) + invalid
        if not steps:
            return self._discard("no valid steps recorded")
        if invalid > self.max_invalid_fraction * total:
            return self._discard(f"{invalid}/{total} steps had unsynchronised streams")
        episode = episode_arrays(steps)
        self.store.append_episode(episode, self.meta)
        self.report.saved.append(len(steps))
        self.log(f"saved episode {self.store.n_episodes - 1}: {len(steps)} steps")


def episode_arrays(steps: list[SyncedObservation]) -> dict[str, np.ndarray]:
    """Stack synced steps into store arrays: observations, timestamp (s from the first step),
    action = pose + width per step, and the demo start/end poses (6,) on every frame."""
    keys = [k for k in steps[0].data if k != schema.TIMESTAMP]
    ep = {k: np.stack([s.data[k] for s in steps]) for k in keys}
    ep[schema.TIMESTAMP] = np.array([s.timestamp for s in steps], np.float64) - steps[0].timestamp
    pos, rot, width = ep[schema.EEF_POS], ep[schema.EEF_ROT], ep[schema.GRIPPER]
    ep[schema.ACTION] = np.concatenate(
        [pos, axis_angle_to_rot6d(rot.astype(np.float64)), width], -1
    ).astype(np.float32)
    pose6 = np.concatenate([pos, rot], -1)
    n = len(steps)
    ep[schema.DEMO_START_POSE] = np.repeat(pose6[:1], n, 0).astype(np.float32)
    ep[schema.DEMO_END_POSE] = np.repeat(pose6[-1:], n, 0).astype(np.float32)
    return ep
