"""Time-stamped action chunks -> a target trajectory sampled at the robot's control rate.

UMI's scheme: a chunk predicted from an observation taken at t_obs has action i due at
t_obs + i * action_dt. When the chunk arrives (after inference) every action due before
arrival + exec_latency is already in the past and dropped; the rest replace the schedule from
that time on, starting from where the current target is (so the robot never jumps). With
temporal ensembling (ACT) overlapping chunks are averaged at each time instead of replaced,
weights exp(-decay * k) with k = 0 for the oldest prediction, which damps the jump at chunk
boundaries. Between scheduled actions the target is interpolated (position and gripper
linearly, rotation by slerp), which lifts the 10 Hz policy to the 100 Hz control rate.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from gelfusion.geometry import axis_angle_to_matrix, matrix_to_axis_angle, rot6d_to_matrix
from gelfusion.hardware.robot import PoseCommand
from gelfusion.hardware.sync import slerp_rotvec


@dataclass
class Waypoints:
    """A piecewise trajectory: strictly increasing times (N,), pos (N,3), rotvec (N,3), width (N,)."""

    times: np.ndarray
    pos: np.ndarray
    rotvec: np.ndarray
    width: np.ndarray

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Interpolated (pos, rotvec, width) at t, holding the ends outside the span."""
        if t <= self.times[0]:
            return self.pos[0], self.rotvec[0], float(self.width[0])
        if t >= self.times[-1]:
            return self.pos[-1], self.rotvec[-1], float(self.width[-1])
        j = int(np.searchsorted(self.times, t))  # times[j-1] < t <= times[j]
        a = (t - self.times[j - 1]) / (self.times[j] - self.times[j - 1])
        pos = (1 - a) * self.pos[j - 1] + a * self.pos[j]
        rot = slerp_rotvec(self.rotvec[j - 1], self.rotvec[j], a)
        return pos, rot, float((1 - a) * self.width[j - 1] + a * self.width[j])


def actions_to_waypoints(times: np.ndarray, actions: np.ndarray) -> Waypoints:
    """(N,) times and (N,10) absolute actions [pos, rot6d, width] -> Waypoints (NaN passes through)."""
    actions = np.asarray(actions, np.float64)
    R = rot6d_to_matrix(actions[:, 3:9])  # (N, 3, 3)
    return Waypoints(
        np.asarray(times, float), actions[:, :3], matrix_to_axis_angle(R), actions[:, 9]
    )


def _mean_rotation(rotvecs: list[np.ndarray], weights: np.ndarray) -> np.ndarray:
    """Weighted chordal mean of rotations: project the weighted matrix sum back onto SO(3)."""
    M = sum(w * axis_angle_to_matrix(r) for w, r in zip(weights, rotvecs))
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return matrix_to_axis_angle(U @ D @ Vt)


@dataclass
class ChunkStats:
    chunks: int = 0
    late_chunks: int = 0  # chunks whose every action was already in the past at arrival
    dropped_actions: int = 0  # actions dropped because they were due before arrival + latency
    rejected_chunks: int = 0  # chunks with NaN/inf values, never scheduled


class ActionSchedule:
    """Thread-safe target trajectory, fed by the inference thread, sampled by the control loop."""

    def __init__(
        self,
        action_dt: float,
        exec_latency_s: float = 0.0,
        ensemble: bool = False,
        ensemble_decay: float = 0.1,
    ):
        self.action_dt = action_dt
        self.exec_latency_s = exec_latency_s
        self.ensemble = ensemble
        self.ensemble_decay = ensemble_decay
        self.stats = ChunkStats()
        self._chunks: list[Waypoints] = []  # one without ensembling, oldest first with it
        self._hold: tuple[np.ndarray, np.ndarray, float] | None = None
        self._lock = threading.Lock()

    def set_hold(self, cmd: PoseCommand) -> None:
        """The target used before any chunk has arrived (the robot's current pose)."""
        with self._lock:
            self._hold = (
                np.asarray(cmd.pos, float),
                np.asarray(cmd.rotvec, float),
                cmd.gripper_width,
            )

    def add_chunk(self, obs_time: float, actions: np.ndarray, arrival: float) -> int:
        """Schedule a (H,10) chunk predicted from an observation at obs_time; returns actions kept
        (0 for a chunk with non-finite values, which is rejected whole)."""
        actions = np.asarray(actions, np.float64)
        if not np.all(np.isfinite(actions)):  # keep the schedule valid; the watchdog sees silence
            with self._lock:
                self.stats.rejected_chunks += 1
            return 0
        times = obs_time + self.action_dt * np.arange(len(actions))
        keep = times >= arrival + self.exec_latency_s
        with self._lock:
            self.stats.chunks += 1
            self.stats.dropped_actions += int((~keep).sum())
            if not keep.any():  # all in the past: go to the last action, one step from now (UMI)
                self.stats.late_chunks += 1
                times = np.array([arrival + self.exec_latency_s + self.action_dt])
                actions, keep = actions[-1:], np.array([True])
            new = actions_to_waypoints(times[keep], actions[keep])
            # start where the control loop samples now (arrival + latency): continuous target
            anchor_t = min(arrival + self.exec_latency_s, new.times[0] - 1e-6)
            anchor = self._sample_locked(anchor_t)
            if anchor is not None:  # start from the current target, not from a jump
                new = Waypoints(
                    np.concatenate([[anchor_t], new.times]),
                    np.concatenate([anchor[0][None], new.pos]),
                    np.concatenate([anchor[1][None], new.rotvec]),
                    np.concatenate([[anchor[2]], new.width]),
                )
            if self.ensemble:
                self._chunks = [c for c in self._chunks if c.times[-1] >= arrival] + [new]
            else:
                self._chunks = [new]
            return int(keep.sum())

    def sample(self, t: float) -> PoseCommand | None:
        """The target at time t (None before any chunk or hold pose)."""
        with self._lock:
            s = self._sample_locked(t)
        return None if s is None else PoseCommand(s[0], s[1], s[2])

    def _sample_locked(self, t: float):
        if not self._chunks:
            return self._hold
        if not self.ensemble:
            return self._chunks[0].sample(t)
        covering = [c for c in self._chunks if c.times[0] <= t <= c.times[-1]]
        if not covering:  # past every chunk's end: hold the newest chunk's last target
            return self._chunks[-1].sample(t)
        samples = [c.sample(t) for c in covering]
        w = np.exp(-self.ensemble_decay * np.arange(len(samples)))  # oldest first, as ACT
        w = w / w.sum()
        pos = sum(wi * s[0] for wi, s in zip(w, samples))
        width = float(sum(wi * s[2] for wi, s in zip(w, samples)))
        if not all(np.all(np.isfinite(s[1])) for s in samples):
            return pos, np.full(3, np.nan), width  # let the safety filter reject it
        return pos, _mean_rotation([s[1] for s in samples], w), width
