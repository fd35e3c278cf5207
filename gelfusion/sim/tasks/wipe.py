"""Surface wiping (paper Sec. 4.1, Appendix C.1): one left-to-right pass erasing ink on a whiteboard.

The eraser is held from reset. The board's height (and a slight slope along the pass) varies per
episode and the board is uniform white, so the wrist camera cannot tell how far down it is: the
policy must find contact (Stage 1) and keep the pressing force in a working band over the whole
pass (Stage 2). The eraser hangs in the grasp on a spring (the gel's shear plus the grip's give):
pressing pushes it up between the pads, so the GelSight images show the handle's edge moving
towards the palm and the tapered handle pressing deeper (more contact area); past `SLIP_LIMIT` the edge leaves the pads' view, the
paper's overpressure. Ink points under a pressing felt sub-pad are erased only while the total
force is in [ERASE_FORCE, DAMAGE_FORCE]; more than 10 cm of ink left is `floating`.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from gelfusion.errors import SimError
from gelfusion.sim.env import DOWN, GelSightGripperEnv
from gelfusion.sim.tasks.wipe_scenarios import (
    BOARD_SIZE,
    INK_SPACING,
    INK_WIDTH,
    TABLE1,
    Scenario,
    ink_strokes,
    sample_scenario,
    test_scenarios,
    train_scenarios,
)

__all__ = [
    "WipeEnv",
    "Expert",
    "Scenario",
    "test_scenarios",
    "train_scenarios",
    "FAILURE_MODES",
    "MAX_STEPS",
]

FAILURE_MODES = ("floating", "overpressure")
MAX_STEPS = 200  # 20 s at 10 Hz; the expert needs 118-143 on the training and test sets
CONTROL_HZ = 10

# --- eraser (TCP frame: +z from the wrist towards the fingertips, fingers along +-y) ---
ERASER_STIFFNESS = 3000.0  # N/m of the spring between grasp and eraser (gel shear + grip give)
ERASER_DAMPING = 25.0  # N s/m, about critical for the eraser's mass
ERASER_MASS = 0.06
HANDLE_TOP = -0.007  # m: the handle's upper edge at rest, 5 mm inside the pads' view (+-12 mm)
HANDLE_BOTTOM = 0.020
HANDLE_HALF_WIDTH = 0.011  # m, half thickness of the handle at its top edge (between the pads)
HANDLE_TAPER = 0.06  # m/m: each side of the handle thickens by 0.6 mm per cm downwards
FELT_HALF = (0.025, 0.06)  # m: the felt is 5 cm along the pass by 12 cm across it
FELT_TOP, FELT_BOTTOM = 0.020, 0.040  # m, TCP z of the felt block's faces
SUBPADS = (2, 4)  # the felt's contact face is split into 2 x 4 sub-pads (local pressure)
# The felt-board contact is frictionless (condim 1): with MuJoCo's soft contacts, felt friction
# made the pressing force chatter in a 60-80 ms sawtooth (+-2 N) that no real eraser shows.
GRIP_WIDTH = 2 * HANDLE_HALF_WIDTH - 0.004  # width command: ~3 N on each pad (measured)

# --- task thresholds ---
ERASE_FORCE = 4.0  # N: below this total pressing force the felt glides over the ink
DAMAGE_FORCE = 12.0  # N: above this the gel is damaged ...
SLIP_LIMIT = 0.0045  # m: ... or the handle's edge is pushed to the rim of the pads' view
RESIDUAL_LIMIT = 0.10  # m of un-erased ink line: more is `floating`
PASS_MARGIN = 0.03  # m: the pass is over once the eraser centre is this far right of the ink
INK_POOL = 192  # visual ink segments pre-allocated in the model


def board_rotation(pitch: float) -> np.ndarray:
    """World rotation of the board: its surface rises by tan(pitch) per metre along +x."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _handle_plate(side: float) -> str:
    """A side of the tapered handle as a thin tilted box; side +1 faces the left pad (+y)."""
    half_h = 0.5 * (HANDLE_BOTTOM - HANDLE_TOP)
    zc = 0.5 * (HANDLE_BOTTOM + HANDLE_TOP)
    tilt = np.arctan(HANDLE_TAPER)
    yc = side * (HANDLE_HALF_WIDTH + HANDLE_TAPER * half_h - 0.002)
    name = "left" if side > 0 else "right"
    return (
        f'<geom name="handle_{name}" type="box" size="0.02 0.002 {half_h:.5f}" pos="0 {yc:.5f} {zc:.5f}"'
        f' euler="{-side * tilt:.5f} 0 0" contype="0" conaffinity="0" material="handle" mass="0.01"/>'
    )


def eraser_body_xml() -> str:
    """The eraser as a child of the gripper body, on a sprung slide along the TCP z axis."""
    nx, ny = SUBPADS
    hx, hy = FELT_HALF[0] / nx, FELT_HALF[1] / ny
    pads = []
    for i in range(nx):
        for j in range(ny):
            x = -FELT_HALF[0] + (2 * i + 1) * hx
            y = -FELT_HALF[1] + (2 * j + 1) * hy
            pads.append(
                f'<geom name="felt_{i}_{j}" type="box" size="{hx:.5f} {hy:.5f} 0.002"'
                f' pos="{x:.5f} {y:.5f} {FELT_BOTTOM - 0.002:.5f}" material="felt" mass="0.001"'
                ' condim="1" solref="0.015 1" solimp="0.9 0.95 0.001"/>'
            )
    core_h = 0.5 * (HANDLE_BOTTOM - HANDLE_TOP)
    block_h = 0.5 * (FELT_BOTTOM - 0.004 - FELT_TOP)
    return f"""
      <body name="eraser" pos="0 0 0" gravcomp="1">
        <joint name="eraser_slide" type="slide" axis="0 0 1" stiffness="{ERASER_STIFFNESS}"
               damping="{ERASER_DAMPING}" range="-0.008 0.002"/>
        <inertial pos="0 0 0.025" mass="{ERASER_MASS}" diaginertia="5e-5 5e-5 5e-5"/>
        {_handle_plate(+1.0)}
        {_handle_plate(-1.0)}
        <geom name="handle_core" type="box" size="0.019 {HANDLE_HALF_WIDTH - 0.003:.5f} {core_h:.5f}"
              pos="0 0 {0.5 * (HANDLE_BOTTOM + HANDLE_TOP):.5f}" contype="0" conaffinity="0"
              group="1" material="handle" mass="0.001"/>
        <geom name="felt_block" type="box" size="{FELT_HALF[0]} {FELT_HALF[1]} {block_h:.5f}"
              pos="0 0 {FELT_TOP + block_h:.5f}" contype="0" conaffinity="0" material="handle" mass="0.001"/>
        {"".join(pads)}
      </body>"""


class WipeEnv(GelSightGripperEnv):
    """The wiping task on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "wipe"
    default_max_steps = MAX_STEPS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        m = self.model
        self.board_body = self.body_id("board")
        self.board_geom = self.geom_id("board")
        self.slide_qadr = m.jnt_qposadr[
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "eraser_slide")
        ]
        nx, ny = SUBPADS
        self.felt_geoms = np.array(
            [self.geom_id(f"felt_{i}_{j}") for i in range(nx) for j in range(ny)]
        )
        self.ink_geoms = np.array([self.geom_id(f"ink_{k}") for k in range(INK_POOL)])
        self.scenario: Scenario | None = None

    @property
    def max_steps(self) -> int:
        """Control steps before truncation (what evaluation loops read)."""
        return self.config.max_episode_steps

    # ------------------------------------------------------------------ scene
    def scene_fragments(self) -> dict[str, str]:
        w, h = BOARD_SIZE[0] / 2, BOARD_SIZE[1] / 2
        ink = "".join(
            f'<geom name="ink_{k}" type="box" size="0.005 {INK_WIDTH / 2} 0.0001" pos="0 0 -0.5"'
            ' contype="0" conaffinity="0" group="1" material="ink"/>'
            for k in range(INK_POOL)
        )
        return {
            "asset": """
    <material name="whiteboard" rgba="0.93 0.93 0.92 1" specular="0.3" shininess="0.6"/>
    <material name="frame" rgba="0.62 0.63 0.66 1"/>
    <material name="ink" rgba="0.08 0.12 0.45 1"/>
    <material name="felt" rgba="0.35 0.35 0.37 1"/>
    <material name="handle" rgba="0.15 0.35 0.75 1"/>""",
            "worldbody": f"""
    <body name="board" pos="0 0 0.05">
      <geom name="board" type="plane" size="{w} {h} 0.01" material="whiteboard" condim="1"/>
      <geom name="board_frame" type="box" size="{w + 0.012} {h + 0.012} 0.006" pos="0 0 -0.0075"
            contype="0" conaffinity="0" group="1" material="frame"/>
      <geom name="board_stand" type="box" size="{w - 0.03} {h - 0.03} 0.1" pos="0 0 -0.11"
            contype="0" conaffinity="0" group="1" material="frame"/>
      {ink}
    </body>""",
            "contact": """
    <pair geom1="left_gel" geom2="handle_left" condim="1" solref="0.015 1" solimp="0.05 0.95 0.004 0.5 2"/>
    <pair geom1="right_gel" geom2="handle_right" condim="1" solref="0.015 1" solimp="0.05 0.95 0.004 0.5 2"/>
    <exclude body1="left_finger" body2="eraser"/>
    <exclude body1="right_finger" body2="eraser"/>""",
        }

    def compose_xml(self) -> str:
        """The base scene with the eraser inserted as a child of the gripper body."""
        xml = super().compose_xml()
        anchor = '<body name="left_finger"'
        if anchor not in xml:
            raise SimError(
                "WipeEnv: gripper.xml has no left_finger body to attach the eraser next to"
            )
        return xml.replace(anchor, eraser_body_xml() + "\n      " + anchor, 1)

    # ------------------------------------------------------------------ episode setup
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._requested = (options or {}).get("scenario")
        if self._requested is not None and not isinstance(self._requested, Scenario):
            raise SimError(
                f"WipeEnv.reset: options['scenario'] must be a wipe Scenario, got {type(self._requested).__name__}"
            )
        return super().reset(seed=seed, options=options)

    def _pick_scenario(self, rng: np.random.Generator) -> Scenario:
        if self._requested is not None:
            return self._requested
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
        sc = self.scenario = self._pick_scenario(rng)
        self.board_R = board_rotation(sc.board_pitch)
        self.board_pos = np.array([0.0, 0.0, sc.board_height])
        start = self.board_point(np.array([sc.start_x, sc.start_y]))
        start[2] += sc.start_gap + FELT_BOTTOM
        return start, DOWN.copy()

    def initial_width(self, rng: np.random.Generator) -> float:
        return GRIP_WIDTH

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
        self.done, self.success, self.failure_mode = False, False, None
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
        if self.done:
            return
        self.felt_forces = self._felt_forces()
        self.board_force = float(self.felt_forces.sum())
        self.peak_force = max(self.peak_force, self.board_force)
        if ERASE_FORCE <= self.board_force <= DAMAGE_FORCE:
            self._erase()
        held = self.gripper_width() < 2 * HANDLE_HALF_WIDTH  # pads still on the handle
        if self.board_force > DAMAGE_FORCE or self.eraser_slide() > SLIP_LIMIT or not held:
            self._finish("overpressure")
        elif (
            self.eraser_board_xy()[0] > self.ink_end_x + PASS_MARGIN
            or self._step_count >= self.config.max_episode_steps
        ):
            self._finish(None if self.ink_remaining() <= RESIDUAL_LIMIT else "floating")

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

    def _finish(self, failure: str | None) -> None:
        self.done, self.failure_mode, self.success = True, failure, failure is None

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
        if self.done:
            info["success"], info["failure_mode"] = self.success, self.failure_mode
        return info

    def task_terminated(self, info: dict[str, Any]) -> bool:
        return self.done

    def task_reward(self, info: dict[str, Any]) -> float:
        return float(info["progress"])


from gelfusion.sim.tasks.wipe_expert import Expert  # noqa: E402  (the expert needs WipeEnv's constants)
