"""Scripted chip picker: descend, close on the chip's ends, lift, carry over the plate, release.

With `privileged_contact=True` the closing is force-targeted: it reads the true pad force and
stops at TARGET_FORCE (a secant search on the width, so every demonstration ends at nearly the
same force whatever the chip's stiffness). With `privileged_contact=False` it closes to a width
computed from what vision gives: the chip's length seen by the camera (with a realistic ~1 mm
error) and a nominal stiffness, since stiffness cannot be seen; that is the "task needs touch"
baseline.

`python -m gelfusion.sim.tasks.chip_pick.calibrate` measures the demonstrations' force proxy
with this expert (the value stored in chip_pick.judge.DEMO_FORCE_PROXY).
"""

from __future__ import annotations

import numpy as np

from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks.chip_pick.judge import TARGET_FORCE
from gelfusion.sim.tasks.chip_pick.scenarios import STIFFNESS_RANGE
from gelfusion.sim.tasks.chip_pick.scene import PLATE_TOP, PLATE_XY

LIFT = 0.06  # m above the grasp height
RELEASE_ABOVE_PLATE = (
    0.035  # m: the TCP (the chip's ends) this far over the plate when the gripper opens
)
VISION_LENGTH_STD = 0.001  # m: error of the chip length read from the wrist image
# Vision has no stiffness: assume the population's mean compliance E[1/k] (log-uniform k), the
# width rule with the least squared error over the chips.
NOMINAL_COMPLIANCE = float(
    (1 / STIFFNESS_RANGE[0] - 1 / STIFFNESS_RANGE[1])
    / np.log(STIFFNESS_RANGE[1] / STIFFNESS_RANGE[0])
)
FAST_STEP, SLOW_STEP, MAX_FORCE_STEP = 0.003, 0.0003, 0.0004  # m of width per control step


class Expert:
    """Phase machine over the privileged state of a `ChipPickEnv` (through `env.unwrapped`)."""

    # Where an offset of the executed TCP cannot wreck the episode (`gelfusion collect
    # --dart-noise`): carrying the held chip to the plate. The script is timed, not closed-loop:
    # after a burst the arm returns to the planned path.
    FREE_SPACE_PHASES = frozenset({"carry"})

    def __init__(self, privileged_contact: bool = True, seed: int = 0):
        self.privileged_contact = privileged_contact
        self.seed = seed
        self.rot6d = np.asarray(matrix_to_rot6d(DOWN), dtype=np.float64).ravel()

    def reset(self, env) -> None:
        self.env = env.unwrapped
        sc = self.env.scenario
        rng = np.random.default_rng([self.seed, sc.seed])
        self.length_seen = sc.length + (
            0.0 if self.privileged_contact else rng.normal(0.0, VISION_LENGTH_STD)
        )
        self.grasp_z = self.env.chip_rest_z()
        self.start = self.env.tcp_pose()[0].copy()
        self.phase, self.t = "descend", 0
        self.width = 0.08
        self.prev: tuple[float, float] | None = None  # (width command, force) at the last step
        compliance = self.env.grasp_compliance() + NOMINAL_COMPLIANCE  # what it knows of the hand
        self.vision_width = self.length_seen - TARGET_FORCE * compliance

    def _action(self, pos, width) -> np.ndarray:
        return np.concatenate([np.asarray(pos, float), self.rot6d, [width]]).astype(np.float32)

    def _next(self, phase: str) -> None:
        self.phase, self.t = phase, 0

    def act(self, obs, info) -> np.ndarray:
        self.t += 1
        above = np.array([self.start[0], self.start[1], self.grasp_z])
        plate = np.array([PLATE_XY[0], PLATE_XY[1], self.grasp_z + LIFT])
        if self.phase == "descend":  # 6 steps down, 5 to settle
            a = min(self.t / 6, 1.0)
            pos = self.start + a * (above - self.start)
            if self.t >= 11:
                self._next("close")
            return self._action(pos, self.width)
        if self.phase == "close":
            self._close(info)
            return self._action(above, self.width)
        if self.phase == "hold":
            if self.t >= 3:
                self._next("lift")
            return self._action(above, self.width)
        if self.phase == "lift":
            pos = above + [0.0, 0.0, min(self.t / 6, 1.0) * LIFT]
            if self.t >= 9:
                self._next("carry")
            return self._action(pos, self.width)
        lifted = above + [0.0, 0.0, LIFT]
        if self.phase == "carry":
            pos = lifted + min(self.t / 11, 1.0) * (plate - lifted)
            if self.t >= 14:
                self._next("lower")
            return self._action(pos, self.width)
        low = np.array([PLATE_XY[0], PLATE_XY[1], PLATE_TOP + RELEASE_ABOVE_PLATE])
        if self.phase == "lower":
            pos = plate + min(self.t / 3, 1.0) * (low - plate)
            if self.t >= 6:
                self._next("release")
            return self._action(pos, self.width)
        # release: open wide and wait above the plate until the env ends the episode
        return self._action(
            low + [0.0, 0.0, min(self.t, 5) * 0.004], min(self.length_seen + 0.015, 0.085)
        )

    def _close(self, info) -> None:
        """Update the width command: fast to just outside the chip, then slow / force-targeted."""
        near = self.length_seen + 0.003
        if self.width > near:
            self.width = max(self.width - FAST_STEP, near)
            return
        if not self.privileged_contact:
            self.width = max(self.width - SLOW_STEP, self.vision_width)
            if self.width <= self.vision_width:
                self._next("hold")
            return
        force = min(info["chip_force_left"], info["chip_force_right"])
        if force >= TARGET_FORCE - 0.03:
            self._next("hold")
            return
        if force < 0.3:  # not yet (firmly) in contact: creep
            step = SLOW_STEP
        else:  # secant step on the local grasp stiffness, never past the target
            k = 300.0
            if self.prev is not None and self.prev[0] - self.width > 1e-5 and force > self.prev[1]:
                k = (force - self.prev[1]) / (self.prev[0] - self.width)
            step = float(
                np.clip(0.8 * (TARGET_FORCE - force) / max(k, 100.0), 5e-5, MAX_FORCE_STEP)
            )
        self.prev = (self.width, force)
        self.width -= step


def run_episode(env, expert: Expert, scenario) -> dict:
    """One expert episode; returns the final info (success, failure_mode, peak force proxy ...)."""
    obs, info = env.reset(options={"scenario": scenario})
    expert.reset(env)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        steps += 1
        if terminated or truncated:
            return {**info, "steps": steps}
