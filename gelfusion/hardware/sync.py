"""Align every stream to the main camera's clock, as UMI does.

Each stream's host timestamps are shifted by its configured latency (a frame received at t was
captured at t - latency). An observation is assembled at a main-camera frame time: other
cameras contribute their nearest frame, the robot state is interpolated (positions linearly,
rotations by slerp, gripper width linearly, with its own latency). A stream whose nearest sample
is further than the tolerance from that time makes the observation invalid instead of stale.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass, field

import numpy as np

from gelfusion import schema
from gelfusion.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from gelfusion.hardware.camera import FrameBuffer


def slerp_rotvec(r0: np.ndarray, r1: np.ndarray, alpha: float) -> np.ndarray:
    """Rotation a fraction alpha of the way from r0 to r1 (axis-angle (3,)), on the geodesic."""
    R0 = axis_angle_to_matrix(np.asarray(r0, np.float64))
    R1 = axis_angle_to_matrix(np.asarray(r1, np.float64))
    delta = matrix_to_axis_angle(R0.T @ R1)  # relative rotation in R0's frame
    return matrix_to_axis_angle(R0 @ axis_angle_to_matrix(alpha * delta))


@dataclass(frozen=True)
class PoseSample:
    """Robot end-effector state at a host monotonic time."""

    timestamp: float
    pos: np.ndarray  # (3,) metres
    rotvec: np.ndarray  # (3,) axis-angle
    gripper: float  # width, metres


class PoseBuffer:
    """Thread-safe ring of robot state samples, interpolated at any time inside its span."""

    def __init__(self, capacity: int = 500):
        self._samples: collections.deque[PoseSample] = collections.deque(maxlen=capacity)
        self._lock = threading.Lock()

    def push(self, sample: PoseSample) -> None:
        with self._lock:
            if self._samples and sample.timestamp <= self._samples[-1].timestamp:
                return  # a repeated state read; keep timestamps strictly increasing
            self._samples.append(sample)

    def samples(self) -> list[PoseSample]:
        with self._lock:
            return list(self._samples)

    def latest(self) -> PoseSample | None:
        with self._lock:
            return self._samples[-1] if self._samples else None

    def interpolate(self, t: float, tolerance: float) -> tuple[np.ndarray, np.ndarray, float] | str:
        """(pos, rotvec, gripper) at time t, or a reason string when t is not covered.

        Inside the buffered span: linear/slerp between the bracketing samples, provided the nearer
        one is within `tolerance`. Outside the span by at most `tolerance`: the end sample.
        """
        s = self.samples()
        if not s:
            return "no robot samples"
        ts = np.array([x.timestamp for x in s])
        if t <= ts[0] or t >= ts[-1]:
            end = s[0] if t <= ts[0] else s[-1]
            gap = abs(t - end.timestamp)
            if gap > tolerance:
                return f"robot state {gap * 1e3:.0f} ms from t (tolerance {tolerance * 1e3:.0f} ms)"
            return end.pos.copy(), end.rotvec.copy(), float(end.gripper)
        j = int(np.searchsorted(ts, t))  # ts[j-1] < t <= ts[j]
        a, b = s[j - 1], s[j]
        nearest = min(t - a.timestamp, b.timestamp - t)
        if nearest > tolerance:  # a hole in the stream: both neighbours too far to trust
            return f"robot state {nearest * 1e3:.0f} ms from t (tolerance {tolerance * 1e3:.0f} ms)"
        alpha = (t - a.timestamp) / (b.timestamp - a.timestamp)
        pos = (1 - alpha) * a.pos + alpha * b.pos
        return (
            pos,
            slerp_rotvec(a.rotvec, b.rotvec, alpha),
            (1 - alpha) * a.gripper + alpha * b.gripper,
        )


@dataclass
class SyncConfig:
    """Per-stream latencies (s, subtracted from host receive times) and the validity tolerance."""

    tolerance_s: float = 0.05  # a stream further than this from the main-camera time is invalid
    camera_latency_s: dict[str, float] = field(default_factory=dict)  # per image key
    robot_latency_s: float = 0.0
    gripper_latency_s: float = 0.0

    def __post_init__(self):
        if self.tolerance_s <= 0:
            raise ValueError(f"{self.tolerance_s=} must be > 0")


@dataclass
class SyncedObservation:
    """One observation at the main camera's (latency-corrected) time, or why it is invalid."""

    timestamp: float
    data: dict[str, np.ndarray]
    valid: bool
    reason: str = ""
    offsets_s: dict[str, float] = field(default_factory=dict)  # stream time - main time


class Synchronizer:
    """Assembles raw observations (schema keys) at main-camera timestamps."""

    def __init__(
        self,
        cameras: dict[str, FrameBuffer],
        robot: PoseBuffer | None,
        config: SyncConfig | None = None,
        main: str = schema.CAMERA,
    ):
        if main not in cameras:
            raise ValueError(f"main camera {main!r} not among {sorted(cameras)}")
        self.cameras, self.robot, self.main = cameras, robot, main
        self.config = config or SyncConfig()

    def _latency(self, key: str) -> float:
        return self.config.camera_latency_s.get(key, 0.0)

    def main_times(self) -> list[tuple[float, int]]:
        """(corrected timestamp, frame index) of the buffered main-camera frames, oldest first."""
        lat = self._latency(self.main)
        return [(f.timestamp - lat, f.index) for f in self.cameras[self.main].frames()]

    def at_index(self, index: int) -> SyncedObservation:
        """The observation at main-camera frame `index` (must still be buffered)."""
        for f in self.cameras[self.main].frames():
            if f.index == index:
                return self._assemble(f.timestamp - self._latency(self.main), f.image)
        return SyncedObservation(float("nan"), {}, False, f"main frame {index} no longer buffered")

    def latest(self) -> SyncedObservation:
        f = self.cameras[self.main].latest()
        if f is None:
            return SyncedObservation(float("nan"), {}, False, f"no frame from {self.main}")
        return self._assemble(f.timestamp - self._latency(self.main), f.image)

    def nearest_main(self, t: float) -> SyncedObservation:
        """The observation at the buffered main frame nearest to corrected time t."""
        f = self.cameras[self.main].nearest(t + self._latency(self.main))
        if f is None:
            return SyncedObservation(float("nan"), {}, False, f"no frame from {self.main}")
        return self._assemble(f.timestamp - self._latency(self.main), f.image)

    def _assemble(self, t: float, main_image: np.ndarray) -> SyncedObservation:
        tol = self.config.tolerance_s
        data = {self.main: main_image}
        offsets = {self.main: 0.0}
        problems = []
        for key, buf in self.cameras.items():
            if key == self.main:
                continue
            lat = self._latency(key)
            f = buf.nearest(t + lat)
            if f is None:
                problems.append(f"no frame from {key}")
                continue
            offsets[key] = f.timestamp - lat - t
            if abs(offsets[key]) > tol:
                problems.append(f"{key} nearest frame {offsets[key] * 1e3:+.0f} ms from main")
            data[key] = f.image
        if self.robot is not None:
            pose = self.robot.interpolate(t + self.config.robot_latency_s, tol)
            grip = self.robot.interpolate(t + self.config.gripper_latency_s, tol)
            if isinstance(pose, str) or isinstance(grip, str):
                problems.append(pose if isinstance(pose, str) else grip)
            else:
                data[schema.EEF_POS] = pose[0].astype(np.float32)
                data[schema.EEF_ROT] = pose[1].astype(np.float32)
                data[schema.GRIPPER] = np.array([grip[2]], np.float32)
        data[schema.TIMESTAMP] = np.float64(t)
        return SyncedObservation(t, data, not problems, "; ".join(problems), offsets)
