"""Threaded OpenCV/V4L2 capture with host monotonic timestamps.

A capture thread reads frames as fast as the device delivers them and keeps a short history in a
`FrameBuffer`; the control loop only ever asks for the latest frame (never blocks on the device).
Video files stand in for devices in tests and replays (paced at the file's frame rate).
"""

from __future__ import annotations

import collections
import glob
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gelfusion.errors import HardwareError

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".mov", ".webm")
SYSFS_V4L = "/sys/class/video4linux"


@dataclass(frozen=True)
class Frame:
    """One image (H, W, 3) uint8 RGB with its host monotonic capture time (s) and sequence index."""

    image: np.ndarray
    timestamp: float
    index: int


@dataclass
class StreamStats:
    """Counters a user checks before trusting a stream."""

    name: str
    frames: int  # frames received
    dropped: int  # frames the device must have produced but we never received (timestamp gaps)
    stale_reads: int  # latest() calls that found only a frame older than the stale bound
    rate_hz: float  # measured over the buffered history
    age_s: float  # age of the newest frame now (inf when none)


class FrameBuffer:
    """Thread-safe ring of the most recent frames of one stream, with drop/stale accounting.

    Written by one producer (a capture thread or a simulator), read by the control loop and the
    synchroniser. `nominal_fps` lets timestamp gaps count as dropped frames.
    """

    def __init__(
        self, name: str, capacity: int = 90, nominal_fps: float | None = None, stale_s: float = 0.2
    ):
        self.name = name
        self.nominal_fps = nominal_fps
        self.stale_s = stale_s
        self._frames: collections.deque[Frame] = collections.deque(maxlen=capacity)
        self._lock = threading.Lock()
        self._count = 0
        self._dropped = 0
        self._stale_reads = 0

    def push(self, image: np.ndarray, timestamp: float | None = None) -> Frame:
        t = time.monotonic() if timestamp is None else float(timestamp)
        with self._lock:
            if self._frames and self.nominal_fps:
                gap = t - self._frames[-1].timestamp
                missing = int(round(gap * self.nominal_fps)) - 1
                self._dropped += max(missing, 0)
            frame = Frame(image, t, self._count)
            self._frames.append(frame)
            self._count += 1
        return frame

    def latest(self, now: float | None = None) -> Frame | None:
        """The newest frame (or None), without waiting; counts a stale read when it is too old."""
        with self._lock:
            frame = self._frames[-1] if self._frames else None
            now = time.monotonic() if now is None else now
            if frame is None or now - frame.timestamp > self.stale_s:
                self._stale_reads += 1
        return frame

    def newest_time(self) -> float | None:
        """Timestamp of the newest frame, without stale accounting (for watchdogs)."""
        with self._lock:
            return self._frames[-1].timestamp if self._frames else None

    def frames(self) -> list[Frame]:
        """A snapshot of the buffered history, oldest first."""
        with self._lock:
            return list(self._frames)

    def nearest(self, t: float) -> Frame | None:
        """The buffered frame whose timestamp is closest to t."""
        frames = self.frames()
        if not frames:
            return None
        ts = np.array([f.timestamp for f in frames])
        return frames[int(np.argmin(np.abs(ts - t)))]

    def stats(self, now: float | None = None) -> StreamStats:
        frames = self.frames()
        now = time.monotonic() if now is None else now
        rate = 0.0
        if len(frames) >= 2:
            span = frames[-1].timestamp - frames[0].timestamp
            rate = (len(frames) - 1) / span if span > 0 else 0.0
        age = now - frames[-1].timestamp if frames else float("inf")
        return StreamStats(self.name, self._count, self._dropped, self._stale_reads, rate, age)


def find_device_by_name(name: str, sysfs: str = SYSFS_V4L) -> str:
    """The /dev/videoN whose V4L2 name (from sysfs) contains `name`; lowest index on ties."""
    matches = []
    for node in sorted(glob.glob(os.path.join(sysfs, "video*"))):
        try:
            dev_name = Path(node, "name").read_text().strip()
        except OSError:
            continue
        if name.lower() in dev_name.lower():
            matches.append((int(os.path.basename(node)[5:] or 0), dev_name))
    if not matches:
        found = [
            Path(n, "name").read_text().strip() for n in glob.glob(os.path.join(sysfs, "video*"))
        ]
        raise HardwareError(f"no video device named like {name!r} under {sysfs} (found {found})")
    return f"/dev/video{min(matches)[0]}"


def resolve_device(device: int | str, sysfs: str = SYSFS_V4L) -> tuple[int | str, bool]:
    """Turn a rig-file device field into what cv2.VideoCapture opens, and whether it is a file.

    Accepts an index (0 or "0"), a /dev/video* path, a video file, or a V4L2 device name.
    """
    if isinstance(device, int) or (isinstance(device, str) and device.isdigit()):
        return int(device), False
    if device.startswith("/dev/"):
        if not os.path.exists(device):
            raise HardwareError(f"camera device {device} does not exist")
        return device, False
    if device.lower().endswith(VIDEO_EXTENSIONS):
        if not os.path.isfile(device):
            raise HardwareError(f"video file {device} does not exist")
        return device, True
    return find_device_by_name(device, sysfs), False


class ThreadedCapture:
    """Reads an OpenCV device or video file in a daemon thread into a FrameBuffer.

    Device settings follow what low-latency capture needs: buffer size 1 (so read() returns the
    newest frame, not one queued seconds ago), and the first `flush` frames discarded (webcams
    deliver a few dark/auto-exposure frames and old buffers at start). Files are paced at their
    own frame rate so they behave like a live camera.
    """

    def __init__(
        self,
        device: int | str,
        name: str = "camera",
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        flush: int = 5,
        stale_s: float = 0.2,
        loop: bool = False,
        sysfs: str = SYSFS_V4L,
        transform=None,
    ):
        self.source, self.is_file = resolve_device(device, sysfs)
        self.name = name
        self._req = (width, height, fps)
        self._flush = flush
        self._loop = loop
        self._fps = fps
        self.buffer = FrameBuffer(name, nominal_fps=fps, stale_s=stale_s)
        self._cap = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: str | None = None
        self.finished = threading.Event()  # set when a (non-looping) file ends
        self.transform = transform  # RGB (H, W, 3) -> processed frame, run in the capture thread

    def start(self) -> ThreadedCapture:
        import cv2

        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            raise HardwareError(f"{self.name}: cannot open {self.source!r} with OpenCV")
        width, height, fps = self._req
        if not self.is_file:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            if width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
            if height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
            if fps:
                cap.set(cv2.CAP_PROP_FPS, fps)
            for _ in range(self._flush):
                cap.grab()
        file_fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
        if self._fps is None:
            self._fps = fps or (file_fps if file_fps > 0 else 30.0)
            self.buffer.nominal_fps = self._fps
        self._cap = cap
        self._thread = threading.Thread(target=self._run, name=f"capture-{self.name}", daemon=True)
        self._thread.start()
        return self

    @property
    def fps(self) -> float | None:
        return self._fps

    def _run(self) -> None:
        import cv2

        period = 1.0 / self._fps
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self.is_file:  # pace like a live camera
                delay = next_t - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
                next_t = max(next_t + period, time.monotonic() - period)
            ok, bgr = self._cap.read()
            t = time.monotonic()
            if not ok:
                if self.is_file and self._loop:
                    self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    continue
                if not self.is_file:
                    self.error = f"{self.name}: read failed on {self.source!r}"
                self.finished.set()
                break
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            self.buffer.push(rgb if self.transform is None else self.transform(rgb), t)

    def latest(self, now: float | None = None) -> Frame | None:
        return self.buffer.latest(now)

    def stats(self) -> StreamStats:
        return self.buffer.stats()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread (joined with a timeout) and release the device."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise HardwareError(f"{self.name}: capture thread did not stop within {timeout} s")
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> ThreadedCapture:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.close()
