"""The wiping env: the board and its ink per scenario, erasing under the pressing felt, the judge.

`reset(options={"scenario": sc})` sets the board's height and slope and lays out the scenario's
ink; each control step measures the board's force on every felt sub-pad and erases the ink points
under the sub-pads that carry their share, while the total force is in the working band.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from gelfusion.errors import SimError
from gelfusion.sim.env import DOWN, GelSightGripperEnv
from gelfusion.sim.tasks.wipe import judge as wipe_judge
from gelfusion.sim.tasks.wipe import scene
from gelfusion.sim.tasks.wipe.judge import DAMAGE_FORCE, ERASE_FORCE, WipeProgress, WipeState
from gelfusion.sim.tasks.wipe.scenarios import (
    INK_SPACING,
    INK_WIDTH,
    TABLE1,
    Scenario,
    ink_strokes,
    sample_scenario,
)
from gelfusion.sim.tasks.wipe.scene import FELT_BOTTOM, FELT_HALF, INK_POOL, SUBPADS

MAX_STEPS = 200  # 20 s at 10 Hz; the expert needs 118-143 on the training and test sets


def board_rotation(pitch: float) -> np.ndarray:
    """World rotation of the board: its surface rises by tan(pitch) per metre along +x."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


class WipeEnv(GelSightGripperEnv):
    """The wiping task on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "wipe"
    default_max_steps = MAX_STEPS
    scenario_type = Scenario
    judge = staticmethod(wipe_judge.judge)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        m = self.model
        self.board_body = self.body_id("board")
        self.board_geom = self.geom_id("board")
        self.slide_qadr = int(m.joint("eraser_slide").qposadr[0])
        nx, ny = SUBPADS
        self.felt_geoms = np.array(
            [self.geom_id(f"felt_{i}_{j}") for i in range(nx) for j in range(ny)]
        )
        self.ink_geoms = np.array([self.geom_id(f"ink_{k}") for k in range(INK_POOL)])

    # ------------------------------------------------------------------ scene
    def build_scene(self, spec: mujoco.MjSpec) -> None:
        scene.build(spec)

    # ------------------------------------------------------------------ episode setup
    def sample_scenario(self, rng: np.random.Generator) -> Scenario:
        """A Table 1 cell drawn in the paper's proportions, then its board, start and ink."""
        cells = list(TABLE1)
        p = np.array([TABLE1[c] for c in cells], float)
        cat, region = cells[rng.choice(len(cells), p=p / p.sum())]
        return sample_scenario(rng, int(rng.integers(2**31)), cat, region)

    def board_point(self, xy: np.ndarray) -> np.ndarray:
        """World position(s) of board-frame surface point(s) (..., 2) -> (..., 3)."""
        xy = np.asarray(xy, float)
        local = np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], axis=-1)
        return local @ self.board_R.T + self.board_pos

    def surface_height(self, x_board: float) -> float:
        """World z of the board surface at board-frame x (privileged)."""
        return float(self.board_point(np.array([x_board, 0.0]))[2])

    def initial_pose(self, rng: np.random.Generator):
        sc = self.scenario
        self.board_R = board_rotation(sc.board_pitch)
        self.board_pos = np.array([0.0, 0.0, sc.board_height])
        start = self.board_point(np.array([sc.start_x, sc.start_y]))
        start[2] += sc.start_gap + FELT_BOTTOM
        return start, DOWN.copy()

    def initial_width(self, rng: np.random.Generator) -> float:
        return scene.GRIP_WIDTH

    def randomize(self, rng: np.random.Generator) -> None:
        m, sc = self.model, self.scenario
        m.body_pos[self.board_body] = self.board_pos
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, self.board_R.ravel())
        m.body_quat[self.board_body] = q
        self.strokes = ink_strokes(sc)
        self.ink_xy = np.concatenate(self.strokes)  # (N, 2) board frame
        self.ink_world = self.board_point(self.ink_xy)
        self.erased = np.zeros(len(self.ink_xy), bool)
        self._layout_ink()
        self.ink_end_x = float(self.ink_xy[:, 0].max())
        self.ink_start_x = float(self.ink_xy[:, 0].min())
        self.peak_force = 0.0
        self.board_force = 0.0
        self.felt_forces = np.zeros(len(self.felt_geoms))

    def _layout_ink(self) -> None:
        """Place one thin box per two ink intervals; the rest of the pool hides under the board."""
        m = self.model
        segs, start = [], 0
        for s in self.strokes:
            n = len(s)
            for a in range(0, n - 1, 2):
                segs.append((start + a, start + min(a + 2, n - 1)))
            start += n
        if len(segs) > INK_POOL:
            raise SimError(f"WipeEnv: the ink needs {len(segs)} segments, the pool has {INK_POOL}")
        self.ink_segments = segs
        for k, g in enumerate(self.ink_geoms):
            if k >= len(segs):
                m.geom_pos[g] = (0.0, 0.0, -0.5)
                m.geom_rgba[g, 3] = 0.0
                continue
            a, b = segs[k]
            p, q = self.ink_xy[a], self.ink_xy[b]
            d = q - p
            yaw = np.arctan2(d[1], d[0])
            m.geom_pos[g] = (*(0.5 * (p + q)), 0.0001)
            m.geom_quat[g] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            m.geom_size[g, 0] = 0.5 * np.linalg.norm(d) + INK_WIDTH / 2
            m.geom_rgba[g] = m.mat_rgba[m.geom_matid[g]]

    # ------------------------------------------------------------------ per step
    def _felt_forces(self) -> np.ndarray:
        """Normal force (N) of the board on each felt sub-pad."""
        m, d = self.model, self.data
        out, f6 = np.zeros(len(self.felt_geoms)), np.zeros(6)
        index = {g: i for i, g in enumerate(self.felt_geoms)}
        for i in range(d.ncon):
            c = d.contact[i]
            if c.efc_address < 0 or self.board_geom not in (c.geom1, c.geom2):
                continue
            other = c.geom2 if c.geom1 == self.board_geom else c.geom1
            if other in index:
                mujoco.mj_contactForce(m, d, i, f6)
                out[index[other]] += max(f6[0], 0.0)
        return out

    def eraser_slide(self) -> float:
        """How far (m) the eraser is pushed up into the grasp (positive = towards the palm)."""
        return float(-self.data.qpos[self.slide_qadr])

    def eraser_board_xy(self) -> np.ndarray:
        """The felt centre in the board frame (x along the pass, y across)."""
        b = self.model.geom_bodyid[self.felt_geoms[0]]
        centre = self.data.xpos[b] + self.data.xmat[b].reshape(3, 3) @ np.array([0, 0, FELT_BOTTOM])
        return ((centre - self.board_pos) @ self.board_R)[:2]

    def after_control_step(self) -> None:
        if self.outcome.done:
            return
        self.felt_forces = self._felt_forces()
        self.board_force = float(self.felt_forces.sum())
        self.peak_force = max(self.peak_force, self.board_force)
        if ERASE_FORCE <= self.board_force <= DAMAGE_FORCE:
            self._erase()

    def _erase(self) -> None:
        """Erase ink points under every sub-pad that carries its share of the pressing force."""
        share = self.board_force / len(self.felt_geoms)
        nx, ny = SUBPADS
        half = np.array([FELT_HALF[0] / nx, FELT_HALF[1] / ny]) + INK_WIDTH / 2
        for g, f in zip(self.felt_geoms, self.felt_forces):
            if f < 0.3 * share:
                continue
            R = self.data.geom_xmat[g].reshape(3, 3)
            local = (self.ink_world - self.data.geom_xpos[g]) @ R  # (N, 3) in the sub-pad frame
            under = np.all(np.abs(local[:, :2]) <= half, axis=1)
            self.erased |= under
        for k, (a, b) in enumerate(self.ink_segments):
            if self.erased[a : b + 1].mean() >= 0.5:
                self.model.geom_rgba[self.ink_geoms[k], 3] = 0.0

    def ink_remaining(self) -> float:
        """Metres of ink line not yet erased."""
        return float((~self.erased).sum() * INK_SPACING)

    # ------------------------------------------------------------------ judge
    def initial_progress(self) -> WipeProgress:
        return WipeProgress()

    def judge_state(self) -> WipeState:
        return WipeState(
            board_force=self.board_force,
            eraser_slide=self.eraser_slide(),
            gripper_width=self.gripper_width(),
            eraser_x=float(self.eraser_board_xy()[0]),
            ink_end_x=self.ink_end_x,
            ink_remaining=self.ink_remaining(),
            erased=float(self.erased.mean()),
            last_step=self.last_step,
        )

    # ------------------------------------------------------------------ info / termination
    def task_info(self) -> dict[str, Any]:
        info = {
            "board_force": self.board_force,
            "felt_forces": self.felt_forces.copy(),
            "peak_force": self.peak_force,
            "eraser_slide": self.eraser_slide(),
            "ink_remaining": self.ink_remaining(),
            "ink_total": len(self.erased) * INK_SPACING,
            "progress": float(self.erased.mean()),
            "board_height": self.surface_height(self.eraser_board_xy()[0]),
            "category": self.scenario.category,
        }
        return info

    def task_reward(self, info: dict[str, Any]) -> float:
        return float(info["progress"])
