"""Threaded capture from a generated video file: pacing, timestamps, drops, stale reads, devices."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from gelfusion.errors import HardwareError
from gelfusion.hardware.camera import (
    FrameBuffer,
    ThreadedCapture,
    find_device_by_name,
    resolve_device,
)


def make_video(path, n=24, fps=30.0, size=(48, 64)):
    """Frame i is a flat grey image of level 10 * i (so frames can be told apart after decoding)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (size[1], size[0]))
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((*size, 3), 10 * i, np.uint8))
    writer.release()
    return path


@pytest.fixture
def video(tmp_path):
    return make_video(tmp_path / "cam.avi")


def test_file_capture_is_paced_at_the_file_rate_with_increasing_timestamps(video):
    with ThreadedCapture(str(video), name="cam") as cap:
        assert cap.finished.wait(5.0)
        frames = cap.buffer.frames()
    assert len(frames) == 24
    ts = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(ts) > 0)
    rate = (len(ts) - 1) / (ts[-1] - ts[0])
    assert 20.0 < rate < 36.0  # 30 fps, loose for a contended 2-core machine
    levels = [int(f.image.mean()) for f in frames]
    assert levels == sorted(levels)  # delivered in order, none skipped by the reader
    assert frames[0].image.shape == (48, 64, 3) and frames[0].image.dtype == np.uint8


def test_latest_returns_without_blocking_while_capturing(video):
    with ThreadedCapture(str(video), name="cam") as cap:
        t0 = time.monotonic()
        for _ in range(200):
            cap.latest()
        assert time.monotonic() - t0 < 0.5


def test_reads_after_the_stream_ends_count_as_stale(video):
    with ThreadedCapture(str(video), name="cam", stale_s=0.05) as cap:
        assert cap.finished.wait(5.0)
        time.sleep(0.1)
        frame = cap.latest()
        assert frame is not None and frame.index == 23
        assert cap.stats().stale_reads == 1
        assert cap.stats().age_s > 0.05


def test_timestamp_gaps_count_as_dropped_frames():
    buf = FrameBuffer("cam", nominal_fps=30.0)
    img = np.zeros((2, 2, 3), np.uint8)
    for t in [0.0, 1 / 30, 2 / 30, 5 / 30, 6 / 30]:  # frames 3 and 4 never arrived
        buf.push(img, t)
    assert buf.stats(now=6 / 30).dropped == 2
    assert buf.nearest(4.4 / 30).timestamp == pytest.approx(5 / 30)


def test_device_name_is_resolved_through_sysfs(tmp_path):
    for idx, name in [
        (0, "Integrated Webcam"),
        (2, "UVC Camera (046d:0825)"),
        (3, "UVC Camera (046d:0825)"),
    ]:
        (tmp_path / f"video{idx}").mkdir()
        (tmp_path / f"video{idx}" / "name").write_text(name + "\n")
    assert find_device_by_name("046d:0825", sysfs=str(tmp_path)) == "/dev/video2"
    with pytest.raises(HardwareError, match="no video device named like 'GelSight'"):
        find_device_by_name("GelSight", sysfs=str(tmp_path))


def test_index_and_missing_paths_are_resolved_or_rejected(tmp_path):
    assert resolve_device(1) == (1, False)
    assert resolve_device("2") == (2, False)
    with pytest.raises(HardwareError, match="does not exist"):
        resolve_device(str(tmp_path / "missing.mp4"))
    with pytest.raises(HardwareError, match="/dev/video99 does not exist"):
        resolve_device("/dev/video99")
