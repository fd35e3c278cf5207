"""Recorder: scripted start/stop/discard, dataset-rate steps, atomic episodes, crash safety, inputs."""

from __future__ import annotations

import multiprocessing
import os
import signal
import struct
import sys
import threading
import time
from pathlib import Path

import numpy as np

from gelfusion import schema
from gelfusion.data.episodes import EpisodeStore
from gelfusion.hardware.recorder import (
    Command,
    GamepadInput,
    KeyboardInput,
    Recorder,
    ScriptedInput,
)
from gelfusion.hardware.robot import RobotState
from gelfusion.hardware.sync import PoseBuffer, SyncConfig, Synchronizer

sys.path.insert(0, str(Path(__file__).parent))
from test_hardware_runner import FakeCamera  # noqa: E402


class SlidingRobot:
    """Moves along +x at 0.1 m/s from when it is built; gripper closes slowly."""

    def __init__(self):
        self.t0 = time.monotonic()

    def get_state(self) -> RobotState:
        t = time.monotonic()
        s = t - self.t0
        return RobotState(
            t, np.array([0.1 * s, 0.0, 0.2]), np.array([np.pi, 0, 0]), 0.05 - 0.01 * s
        )

    def command(self, cmd):
        raise AssertionError("the recorder must never command the robot")

    def stop(self):
        pass


def record(store, events, timeout=30.0, extra_camera=None, log=lambda message: None):
    # Every script ends with QUIT; the timeout only guards against a hang. It was 3 s, and on a
    # loaded CPU saving the first episode took long enough that the run ended before START #2.
    with FakeCamera(schema.CAMERA) as cam:
        cameras = {schema.CAMERA: cam.buffer}
        if extra_camera is not None:
            cameras[schema.GEL_LEFT] = extra_camera.buffer
        # 100 ms: the 100 Hz robot polling may stall on a busy CPU; the 2 fps stream still fails it
        sync = Synchronizer(cameras, PoseBuffer(), SyncConfig(tolerance_s=0.1))
        rec = Recorder(sync, store, SlidingRobot(), ScriptedInput(events), rate_hz=10.0, log=log)
        return rec.run(timeout_s=timeout)


def test_recorder_saves_stopped_episodes_and_drops_discarded_ones(tmp_path):
    store = EpisodeStore.create(tmp_path / "teleop.zarr")
    events = [
        (0.1, Command.START),
        (1.1, Command.STOP),
        (1.2, Command.START),
        (1.5, Command.DISCARD),
        (1.6, Command.QUIT),
    ]
    report = record(store, events)
    assert store.n_episodes == 1 and report.discarded == ["discarded by the operator"]
    ep = store.get_episode(0)
    n = len(ep[schema.ACTION])
    dt = np.diff(ep[schema.TIMESTAMP])  # every third 30 Hz frame
    assert 7 <= n <= 12, dt  # 1 s at 10 Hz
    # loose where a contended CPU delays single frames; the grid itself must hold
    assert abs(np.median(dt) - 0.1) < 0.01 and np.mean(np.abs(dt - 0.1) < 0.02) >= 0.75, dt
    speed = np.diff(ep[schema.EEF_POS][:, 0]) / dt  # robot state interpolated at the frame times
    np.testing.assert_allclose(speed, 0.1, rtol=0.05)
    np.testing.assert_allclose(ep[schema.ACTION][:, :3], ep[schema.EEF_POS], atol=1e-6)
    np.testing.assert_allclose(ep[schema.ACTION][:, 9:], ep[schema.GRIPPER], atol=1e-6)
    assert ep[schema.CAMERA].shape[1:] == (24, 24, 3)
    np.testing.assert_allclose(
        ep[schema.DEMO_START_POSE],
        np.repeat(ep[schema.DEMO_START_POSE][:1], len(ep[schema.ACTION]), 0),
    )
    assert store.episode_meta(0)["source"] == "teleop"


def test_episode_with_unsynchronised_streams_is_not_saved(tmp_path):
    store = EpisodeStore.create(tmp_path / "teleop.zarr")
    with FakeCamera(schema.GEL_LEFT, fps=2.0) as slow_gel:  # nearest frame often > 50 ms away
        report = record(
            store,
            [(0.1, Command.START), (1.0, Command.STOP), (1.1, Command.QUIT)],
            extra_camera=slow_gel,
        )
    assert store.n_episodes == 0
    assert "unsynchronised" in report.discarded[0] and report.invalid_steps > 0


def _record_then_die(path: str) -> None:
    """Child process: save one episode, start a second, and get SIGKILLed in the middle of it."""
    store = EpisodeStore.create(path)

    def die_during_episode_2(message: str) -> None:
        if message.startswith("recording episode 1"):  # episode 0 is saved by now
            threading.Timer(0.3, lambda: os.kill(os.getpid(), signal.SIGKILL)).start()

    events = [(0.05, Command.START), (0.6, Command.STOP), (0.7, Command.START)]
    record(store, events, timeout=20.0, log=die_during_episode_2)


def test_a_crash_loses_only_the_episode_in_progress(tmp_path):
    path = tmp_path / "teleop.zarr"
    # fork: the child inherits the imported modules (a fresh interpreter spends seconds on torch)
    child = multiprocessing.get_context("fork").Process(target=_record_then_die, args=(str(path),))
    child.start()
    child.join(30.0)
    assert child.exitcode == -signal.SIGKILL
    store = EpisodeStore(path, mode="a")  # reopening for writing repairs any partial append
    assert store.n_episodes == 1
    assert 4 <= store.episode_lengths()[0] <= 7
    store.validate()


def test_keyboard_keys_map_to_commands():
    r, w = os.pipe()
    try:
        kb = KeyboardInput(fd=r)
        os.write(w, b"sxEdq")
        assert kb.poll() == [Command.START, Command.STOP, Command.DISCARD, Command.QUIT]
        assert kb.poll() == []
    finally:
        os.close(r)
        os.close(w)


def test_gamepad_button_presses_map_to_commands_and_releases_do_not(tmp_path):
    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    pad = GamepadInput(str(fifo))
    w = os.open(fifo, os.O_WRONLY)
    try:
        ev = struct.Struct("<IhBB")
        os.write(w, ev.pack(0, 1, 0x81, 0))  # init-time state of button 0: ignored
        os.write(w, ev.pack(10, 1, 0x01, 0) + ev.pack(20, 0, 0x01, 0))  # press + release A
        os.write(
            w, ev.pack(30, 1, 0x01, 2) + ev.pack(40, 1, 0x02, 1)[:5]
        )  # press X, half an axis event
        assert pad.poll() == [Command.START, Command.DISCARD]
        os.write(w, ev.pack(40, 1, 0x02, 1)[5:] + ev.pack(50, 1, 0x01, 1))
        assert pad.poll() == [Command.STOP]
    finally:
        os.close(w)
        pad.close()
