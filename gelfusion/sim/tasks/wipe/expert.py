"""Scripted wiping demonstrator: find the board by touch, then one left-to-right pass at a set force.

Both modes approach fast to 1.5 cm above a vision estimate of the board plane (height error of
several millimetres, slope error of ~0.5 degrees: a uniform white board gives the wrist camera
little depth) and follow the ink's path, which is visible. They differ only in the contact signal:
with `privileged_contact=True` the expert descends slowly until the true board force says contact,
then regulates that force over the pass (an admittance loop, as a teleoperator feeling the board);
with `privileged_contact=False` it presses to the depth that would give the target force if the
estimate were right, open loop.
"""

from __future__ import annotations

import numpy as np

from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks.wipe.judge import PASS_MARGIN
from gelfusion.sim.tasks.wipe.scenarios import wipe_path
from gelfusion.sim.tasks.wipe.scene import FELT_BOTTOM, GRIP_WIDTH

CONTACT_FORCE = 1.0  # N: the descent stops here and force regulation starts
SETTLE_TOLERANCE = 1.5  # N: the pass starts once the force is this close to the target
# N per metre of commanded press depth (arm coupling in series with the eraser spring), measured:
# 2 / 4 / 6 / 8 / 10 mm below the surface hold 2.7 / 5.2 / 7.8 / 10.3 / 12.5 N.
PRESS_STIFFNESS = 1290.0


class Expert:
    """`act(obs, info) -> (10,)` absolute action; privileged state read through `env.unwrapped`."""

    # Where an offset of the executed TCP cannot wreck the episode (`gelfusion collect
    # --dart-noise`): moving to the board and away from it, not pressing on it.
    FREE_SPACE_PHASES = frozenset({"approach", "lift"})

    def __init__(
        self,
        privileged_contact: bool = True,
        seed: int = 0,
        target_force: float = 8.0,
        speed: float = 0.05,
        height_error_std: float = 0.004,
        slope_error_std_deg: float = 0.5,
    ):
        self.privileged_contact = privileged_contact
        self.seed = seed
        self.target_force = target_force
        self.speed = speed  # m/s along the pass
        self.height_error_std = height_error_std  # m: monocular depth on a uniform white board
        self.slope_error_std = np.deg2rad(slope_error_std_deg)
        self.env = None

    def reset(self, env) -> None:
        u = self.env = env.unwrapped
        self._felt_bottom, self._width = FELT_BOTTOM, GRIP_WIDTH
        sc = u.scenario
        rng = np.random.default_rng([self.seed, sc.seed])
        self.x_start = u.ink_start_x - 0.035
        self.x_end = u.ink_end_x + PASS_MARGIN + 0.02
        self.xs = np.arange(self.x_start - 0.1, self.x_end + 0.1, 0.005)
        ys = wipe_path(u.ink_xy, self.xs)
        self.ys = np.convolve(
            np.pad(ys, 4, mode="edge"), np.ones(9) / 9, mode="valid"
        )  # smooth the path
        self.stiffness = PRESS_STIFFNESS
        self.height_error = rng.normal(0.0, self.height_error_std)
        self.slope_error = np.tan(rng.normal(0.0, self.slope_error_std))
        self.phase = "approach"
        pos, _ = u.tcp_pose()
        self.cmd = pos.copy()
        self.x = float(((pos - u.board_pos) @ u.board_R)[0])
        self.y = float(((pos - u.board_pos) @ u.board_R)[1])
        self.press = 0.0  # m below the (estimated) surface the felt is commanded

    def board_height(self, x: float) -> float:
        """The surface height the expert believes at board x: the vision estimate of the board plane
        (true plane + height and slope errors). Both modes use it; touch corrects it by force."""
        return (
            self.env.surface_height(x) + self.height_error + self.slope_error * (x - self.x_start)
        )

    def _path_y(self, x: float) -> float:
        return float(np.interp(x, self.xs, self.ys))

    def act(self, obs, info) -> np.ndarray:
        u = self.env
        dt = 1.0 / u.config.control_hz
        force = float(info.get("board_force", 0.0))
        hover = 0.015
        if self.phase == "approach":
            gx, gy = self.x_start, self._path_y(self.x_start)
            step = 0.08 * dt
            d = np.array([gx - self.x, gy - self.y])
            n = np.linalg.norm(d)
            self.x, self.y = (
                (gx, gy) if n <= step else (self.x + d[0] * step / n, self.y + d[1] * step / n)
            )
            goal_z = self.board_height(self.x) + self._felt_bottom + hover
            z = self.cmd[2] + np.clip(goal_z - self.cmd[2], -0.05 * dt, 0.05 * dt)
            self.press = self.board_height(self.x) + self._felt_bottom - z
            if self.privileged_contact and force > CONTACT_FORCE:  # the board is higher than seen
                self.phase = "settle"
            elif n <= step and abs(goal_z - z) < 1e-4:
                self.phase = "descend"
        elif self.phase == "descend":
            self.press += 0.01 * dt
            target = self.target_force / self.stiffness
            if self.privileged_contact and force > CONTACT_FORCE:
                self.phase = "settle"
            elif not self.privileged_contact and self.press >= target:
                self.press, self.phase = target, "wipe"
        elif self.phase in ("settle", "wipe"):
            if self.privileged_contact:  # admittance: press deeper when the force is low
                self.press += 0.35 * (self.target_force - force) / self.stiffness
                if self.phase == "settle" and abs(force - self.target_force) < SETTLE_TOLERANCE:
                    self.phase = "wipe"
            if self.phase == "wipe":
                self.x += self.speed * dt
                self.y = self._path_y(self.x)
                if self.x >= self.x_end:
                    self.phase = "lift"
        elif self.phase == "lift":
            self.press -= 0.02 * dt
        z = self.board_height(self.x) + self._felt_bottom - self.press
        xy = u.board_point(np.array([self.x, self.y]))[:2]
        self.cmd = np.array([xy[0], xy[1], z])
        rot6d = np.asarray(matrix_to_rot6d(DOWN)).reshape(-1)
        return np.concatenate([self.cmd, rot6d, [self._width]]).astype(np.float32)
