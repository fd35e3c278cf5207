"""Fragile chip picking (paper Sec. 4.3, Appendix C.3): grasp a saddle-shaped chip by its ends,
carry it over a plate and drop it in, without breaking it.

Chips vary in size and stiffness between episodes, so no fixed gripper width gives the target
grip force: the size is visible to the wrist camera, the stiffness is not. The grip force shows
in the GelSight images: each chip end is a convex rim of constant shape (radius CAP_RADIUS) whose
contact patch grows with the gel's indentation, and the gel-chip contact is a linear spring
(GEL_STIFFNESS), so the binarized background residual (`gelfusion.tactile.force_proxy`) grows
with force the same way for every chip. The chip is two rigid halves on a sprung slide joint
(its compliance); it breaks (visibly darkens and collapses) when a pad's normal force exceeds
BREAK_FORCE. Success, as the paper measures it: the force proxy at maximal deformation is within
20 % of the demonstrations' mean (DEMO_FORCE_PROXY), the chip is intact and lands on the plate.

Failure modes: `broken` (too forceful: the chip cracked, or the proxy is over the band),
`too_gentle` (proxy under the band, or the chip slipped out of the closed fingers), and
`missed_plate` (a grasp in the band, but the chip ends elsewhere or is still held at MAX_STEPS).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import mujoco
import numpy as np

from gelfusion import tactile
from gelfusion.errors import SimError
from gelfusion.sim.env import DOWN, GelSightGripperEnv

# --- chip population (metres, N/m) ---
LENGTH_RANGE = (0.046, 0.062)  # apex-to-apex along the grasp axis (world y)
WIDTH_RATIO_RANGE = (0.70, 0.85)  # lateral extent / length
SADDLE_RANGE = (0.004, 0.007)  # the ends rise (and the sides drop) this much from the centre
STIFFNESS_RANGE = (400.0, 4000.0)  # the chip's own spring, log-uniform; invisible to the camera
CHIP_MASS = 0.004  # kg, the two halves together
CHIP_THICKNESS = 0.0015
# --- contact and breaking ---
CAP_RADIUS = 0.045  # in-plane radius of each end rim; > L/2 keeps the squeezed chip from yawing out
CAP_HALF_CHORD = 0.011
CAP_HALF_HEIGHT = 0.002
# |y| and z of the caps' apexes in the MJCF: the largest chip. Caps are moved inwards per chip at
# reset; they must stay inside the body's compiled bounding volume, or the midphase drops contacts.
CAP_NOMINAL = (LENGTH_RANGE[1] / 2, SADDLE_RANGE[1])
# Gel-chip contact (the caps have priority over the pad): direct stiffness and damping, so the
# indentation per newton does not depend on the chip's 4 g mass as a time-constant solref would;
# the damping keeps the chip from tipping on its holder when the pads first touch it.
GEL_SOLREF = (-7000.0, -100.0)
GEL_SOLIMP = (0.95, 0.95, 0.001, 0.5, 2.0)
GEL_STIFFNESS = 1450.0  # N/m: normal force per metre of indentation GEL_SOLREF gives (measured)
BREAK_FORCE = 1.9  # N on either pad: the chip cracks (near the band's top, see TARGET_FORCE)
# N: the demonstrations squeeze with 87 % of the breaking force; at 64 px the +-20 % proxy band
# spans about 1.43-1.85 N (the proxy grows faster than linearly with force).
TARGET_FORCE = 1.65
BAND = 0.20  # success: force proxy within +-20 % of the demonstrations' mean (the paper's rule)
# Mean force proxy (binarized residual mean, averaged over the two pads) at maximal deformation
# over the privileged expert's demonstrations on train_scenarios(50, seed=0), per GelSight image
# width (the fraction of pixels over the threshold depends on the resolution); measured with
# `python -m gelfusion.sim.tasks.chip_pick_expert --calibrate --size small|paper` on the sensor
# model of 2026-12-13 (tactile threshold 20/255): 50/50 delivered, std 0.0005 / 0.0004 (cv < 1 %).
DEMO_FORCE_PROXY = {64: 0.0608, 224: 0.0474}
# --- scene layout (world, z up, table at z = 0) ---
STAND_TOP = 0.030  # the chip rests on a slim holder so the fingertips reach under its ends
STAND_RADIUS = 0.010
CHIP_XY = np.array([0.0, 0.0])
PLATE_XY = np.array([0.16, 0.0])
PLATE_RADIUS = 0.065
PLATE_TOP = 0.006
APPROACH_HEIGHT = 0.07  # the TCP starts this far above the chip's ends
# --- facets that draw the saddle for the wrist camera (visual group 1; the gel sensor ignores them)
FACETS_U, FACETS_V = 8, 6
CHIP_RGBA = (0.93, 0.76, 0.36, 1.0)
BROKEN_RGBA = (0.45, 0.30, 0.12, 1.0)

FAILURE_MODES = ("broken", "too_gentle", "missed_plate")
CONTROL_HZ = 10
MAX_STEPS = 150
CHIP_BODIES = ("chip", "chip_b")


@dataclass
class Scenario:
    """One chip: its size (visible), its stiffness (only felt), and the seed of the episode."""

    seed: int
    category: str  # "<small|medium|large>-<soft|medium|stiff>"
    length: float  # m, end to end along the grasp axis
    width: float  # m, lateral extent
    saddle: float  # m, rise of the ends above the centre
    stiffness: float  # N/m, the chip's spring between its halves

    def to_dict(self) -> dict:
        return asdict(self)


def categorize(length: float, stiffness: float) -> str:
    lo, hi = LENGTH_RANGE
    t = (length - lo) / (hi - lo)
    size = "small" if t < 1 / 3 else "medium" if t < 2 / 3 else "large"
    s = np.log(stiffness / STIFFNESS_RANGE[0]) / np.log(STIFFNESS_RANGE[1] / STIFFNESS_RANGE[0])
    stiff = "soft" if s < 1 / 3 else "medium" if s < 2 / 3 else "stiff"
    return f"{size}-{stiff}"


def make_scenario(seed: int, length_u: float, stiff_u: float, rng: np.random.Generator) -> Scenario:
    """A chip from unit coordinates of its size and (log) stiffness, plus random shape details."""
    length = LENGTH_RANGE[0] + length_u * (LENGTH_RANGE[1] - LENGTH_RANGE[0])
    k0, k1 = STIFFNESS_RANGE
    stiffness = float(k0 * (k1 / k0) ** stiff_u)
    width = length * rng.uniform(*WIDTH_RATIO_RANGE)
    saddle = rng.uniform(*SADDLE_RANGE)
    return Scenario(
        int(seed),
        categorize(length, stiffness),
        float(length),
        float(width),
        float(saddle),
        stiffness,
    )


def sample_scenario(rng: np.random.Generator, seed: int = 0) -> Scenario:
    return make_scenario(seed, rng.uniform(), rng.uniform(), rng)


def train_scenarios(n: int = 50, seed: int = 0) -> list[Scenario]:
    """The demonstrations' chips: sizes and log-stiffnesses uniform over their ranges (paper: 50)."""
    rng = np.random.default_rng(seed)
    return [sample_scenario(rng, seed=seed * 100_000 + i) for i in range(n)]


def test_scenarios() -> list[Scenario]:
    """The paper's 10 evaluation trials: a Latin hypercube over size x stiffness (seed 2025), so
    the ten chips cover every size and stiffness decile once; episode seeds 9000..9009."""
    rng = np.random.default_rng(2025)
    n = 10
    size_u = (rng.permutation(n) + rng.uniform(size=n)) / n
    stiff_u = (rng.permutation(n) + rng.uniform(size=n)) / n
    return [make_scenario(9000 + i, size_u[i], stiff_u[i], rng) for i in range(n)]


# ----------------------------------------------------------------------------------------------
# scene
# ----------------------------------------------------------------------------------------------
def cap_vertices(sign: int) -> str:
    """A convex rim piece (mesh vertices, chip frame at its apex) bulging towards `sign` * y."""
    amax = np.arcsin(CAP_HALF_CHORD / CAP_RADIUS)
    pts = [
        (CAP_RADIUS * np.sin(a), sign * (CAP_RADIUS * np.cos(a) - CAP_RADIUS))
        for a in np.linspace(-amax, amax, 12)
    ]
    back = sign * (CAP_RADIUS * np.cos(amax) - CAP_RADIUS - 0.002)
    pts += [(CAP_HALF_CHORD, back), (-CAP_HALF_CHORD, back)]
    verts = [(x, y, z) for x, y in pts for z in (-CAP_HALF_HEIGHT, CAP_HALF_HEIGHT)]
    return " ".join(f"{c:.6f}" for v in verts for c in v)


def facet_cells() -> list[tuple[float, float, float, float]]:
    """Cells (u, v, du, dv) of the unit disc in saddle coordinates (u along the grasp axis)."""
    cells = []
    du, dv = 2.0 / FACETS_U, 2.0 / FACETS_V
    for i in range(FACETS_U):
        for j in range(FACETS_V):
            u, v = -1 + du * (i + 0.5), -1 + dv * (j + 0.5)
            if u * u + v * v <= 1.0:
                cells.append((u, v, du, dv))
    return cells


CELLS = facet_cells()


def chip_xml() -> str:
    """The chip (two halves on a sprung slide joint), its holder, and the plate; sizes set at reset."""
    contact = (
        f'priority="3" condim="4" friction="1.2 0.01 0.001" solref="{GEL_SOLREF[0]} {GEL_SOLREF[1]}" '
        f'solimp="{" ".join(str(s) for s in GEL_SOLIMP)}"'
    )
    rgba = " ".join(str(c) for c in CHIP_RGBA)
    facets = {0: [], 1: []}
    a, b = LENGTH_RANGE[1] / 2, LENGTH_RANGE[1] * WIDTH_RATIO_RANGE[1] / 2
    for n, (u, v, _du, _dv) in enumerate(CELLS):
        half = 0 if u < 0 else 1
        # placed off the body origin: a geom compiled at the origin is flagged "same frame as the
        # body" and MuJoCo would then ignore the per-chip geom_pos written at reset
        facets[half].append(
            f'<geom name="chip_facet{n}" type="box" size="0.003 0.003 {CHIP_THICKNESS / 2}" group="1" '
            f'pos="{b * v:.4f} {a * u:.4f} 0.001" contype="0" conaffinity="0" rgba="{rgba}" mass="0"/>'
        )
    m_half = CHIP_MASS / 2
    rim = "".join(
        f'<geom name="plate_rim{i}" type="box" size="0.004 {PLATE_RADIUS * np.tan(np.pi / 16):.4f} 0.008" '
        f'pos="{PLATE_XY[0] + PLATE_RADIUS * np.cos(a):.4f} {PLATE_XY[1] + PLATE_RADIUS * np.sin(a):.4f} 0.008" '
        f'euler="0 0 {a:.4f}" rgba="0.92 0.92 0.95 1"/>'
        for i, a in enumerate(np.linspace(0, 2 * np.pi, 16, endpoint=False))
    )
    return f"""
    <geom name="chip_stand" type="cylinder" size="{STAND_RADIUS} {STAND_TOP / 2}"
          pos="{CHIP_XY[0]} {CHIP_XY[1]} {STAND_TOP / 2}" rgba="0.55 0.57 0.6 1" friction="0.1"/>
    <geom name="plate" type="cylinder" size="{PLATE_RADIUS} {PLATE_TOP / 2}"
          pos="{PLATE_XY[0]} {PLATE_XY[1]} {PLATE_TOP / 2}" rgba="0.95 0.95 0.97 1"/>
    {rim}
    <body name="chip" pos="{CHIP_XY[0]} {CHIP_XY[1]} {STAND_TOP + 0.001}">
      <freejoint name="chip_free"/>
      <inertial pos="0 -0.012 0.002" mass="{m_half}" diaginertia="2e-7 1e-7 2e-7"/>
      <geom name="chip_core" type="box" size="0.008 0.008 0.0008" friction="0.1" rgba="{rgba}" group="2"/>
      <geom name="chip_end_a" type="mesh" mesh="chip_cap_a" pos="0 {-CAP_NOMINAL[0]} {CAP_NOMINAL[1]}" rgba="{rgba}" {contact}/>
      {"".join(facets[0])}
      <body name="chip_b">
        <inertial pos="0 0.012 0.002" mass="{m_half}" diaginertia="2e-7 1e-7 2e-7"/>
        <joint name="chip_flex" type="slide" axis="0 1 0" stiffness="1000" damping="1" armature="0.002"
               range="-0.008 0.001"/>
        <geom name="chip_end_b" type="mesh" mesh="chip_cap_b" pos="0 {CAP_NOMINAL[0]} {CAP_NOMINAL[1]}" rgba="{rgba}" {contact}/>
        {"".join(facets[1])}
      </body>
    </body>
"""


def chip_assets() -> str:
    return f'<mesh name="chip_cap_a" vertex="{cap_vertices(-1)}"/><mesh name="chip_cap_b" vertex="{cap_vertices(1)}"/>'


def _quat_z_to(n: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) rotating +z onto the unit vector n."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s, c = np.linalg.norm(axis), float(z @ n)
    if s < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    half = 0.5 * np.arctan2(s, c)
    return np.concatenate([[np.cos(half)], np.sin(half) * axis / s])


class ChipTracker:
    """Judges one episode from plain state: breaking, peak force proxy, slip, landing on the plate."""

    def __init__(self, scenario: Scenario, demo_proxy: float):
        self.scenario = scenario
        self.demo_proxy = demo_proxy
        self.broken = False
        self.lifted = False
        self.slipped = False
        self.out_of_hand = False
        self.peak_proxy = 0.0
        self.peak_force = 0.0
        self.rest_steps = 0
        self.done = False
        self.success = False
        self.failure_mode: str | None = None

    def update(
        self,
        forces: tuple[float, float],
        proxy: float,
        chip_pos: np.ndarray,
        chip_speed: float,
        rest_z: float,
        width_cmd: float,
        last_step: bool,
    ) -> None:
        if self.done:
            return
        in_hand = min(forces) > 0.02
        self.peak_force = max(self.peak_force, max(forces))
        self.peak_proxy = max(self.peak_proxy, proxy)  # the moment of maximal deformation
        if max(forces) > BREAK_FORCE:
            self.broken = True
        if in_hand and chip_pos[2] > rest_z + 0.01:
            self.lifted = True
        if self.lifted and not in_hand and not self.out_of_hand:
            self.out_of_hand = True
            # lost while the fingers were still commanded closed on it: a slip, not a release
            self.slipped = width_cmd < self.scenario.length - 0.001
        fell = chip_pos[2] < STAND_TOP - 0.005
        resting = chip_speed < 0.02
        self.rest_steps = (
            self.rest_steps + 1 if (resting and not in_hand and (self.lifted or fell)) else 0
        )
        if self.broken or self.rest_steps >= 3 or last_step:
            self.finish(chip_pos)

    def relative_force(self) -> float:
        return self.peak_proxy / self.demo_proxy if self.demo_proxy > 0 else float("nan")

    def finish(self, chip_pos: np.ndarray) -> None:
        self.done = True
        rel = self.relative_force()
        on_plate = bool(
            np.linalg.norm(chip_pos[:2] - PLATE_XY) < PLATE_RADIUS - 0.004
            and chip_pos[2] < PLATE_TOP + 0.02
        )
        if self.broken or rel > 1 + BAND:
            self.failure_mode = "broken"
        elif rel < 1 - BAND or self.slipped:
            self.failure_mode = "too_gentle"
        elif not on_plate:
            self.failure_mode = "missed_plate"
        self.success = self.failure_mode is None


class ChipPickEnv(GelSightGripperEnv):
    """Fragile chip picking on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "chip_pick"
    default_max_steps = MAX_STEPS

    def __init__(self, demo_force_proxy: float | None = None, **kwargs):
        super().__init__(**kwargs)
        gel_width = self.config.gel_size[1]
        if demo_force_proxy is None and self.config.render and gel_width not in DEMO_FORCE_PROXY:
            raise SimError(
                f"ChipPickEnv: no demonstration force proxy for {gel_width} px GelSight images "
                f"(known: {sorted(DEMO_FORCE_PROXY)}); measure it with `python -m "
                "gelfusion.sim.tasks.chip_pick_expert --calibrate` and pass demo_force_proxy="
            )
        self._demo_proxy = (
            demo_force_proxy
            if demo_force_proxy is not None
            else DEMO_FORCE_PROXY.get(gel_width, 1.0)
        )
        m = self.model
        self.chip_body = self.body_id("chip")
        self.flex_joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "chip_flex")
        self.facet_geoms = [self.geom_id(f"chip_facet{i}") for i in range(len(CELLS))]
        self.cap_geoms = (self.geom_id("chip_end_a"), self.geom_id("chip_end_b"))
        self.core_geom = self.geom_id("chip_core")
        # MuJoCo recentres meshes at compile time (geom_pos/quat absorb the offset): keep it
        self._cap_pos0 = [m.geom_pos[g].copy() for g in self.cap_geoms]
        self.scenario: Scenario | None = None
        self.tracker: ChipTracker | None = None
        self._pending: Scenario | None = None
        self._proxy = 0.0

    # --- hooks
    def scene_fragments(self) -> dict[str, str]:
        return {"asset": chip_assets(), "worldbody": chip_xml()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._pending = (options or {}).get("scenario")
        if self._pending is not None and not isinstance(self._pending, Scenario):
            raise SimError(
                f"ChipPickEnv.reset: options['scenario'] must be a Scenario, got {type(self._pending).__name__}"
            )
        if seed is None and self._pending is not None:
            seed = self._pending.seed
        return super().reset(seed=seed, options=options)

    def chip_rest_z(self, scenario: Scenario | None = None) -> float:
        """Height of the chip's ends (the grasp height of the TCP) as it rests on its holder."""
        sc = scenario or self.scenario
        return STAND_TOP + 0.0008 + sc.saddle

    def initial_pose(self, rng: np.random.Generator):
        # the scenario is not drawn yet: the start height uses the highest possible chip
        return np.array(
            [CHIP_XY[0], CHIP_XY[1], STAND_TOP + 0.0008 + SADDLE_RANGE[1] + APPROACH_HEIGHT]
        ), DOWN.copy()

    def initial_width(self, rng: np.random.Generator) -> float:
        return 0.08

    def randomize(self, rng: np.random.Generator) -> None:
        sc = (
            self._pending
            if self._pending is not None
            else sample_scenario(rng, seed=int(rng.integers(2**31)))
        )
        self.scenario = sc
        self._apply_chip(sc)
        self.set_free_body_pose("chip", np.array([CHIP_XY[0], CHIP_XY[1], STAND_TOP + 0.0008]))
        self.data.qpos[self.model.jnt_qposadr[self.flex_joint]] = 0.0
        self.tracker = ChipTracker(sc, self.demo_proxy())

    def _apply_chip(self, sc: Scenario) -> None:
        """Resize and recolour the chip in place (the model is reused across episodes)."""
        m = self.model
        a, b, h = sc.length / 2 - 0.001, sc.width / 2, sc.saddle
        du, dv = 2.0 / FACETS_U, 2.0 / FACETS_V
        for g, (u, v, _, _) in zip(self.facet_geoms, CELLS):
            m.geom_sameframe[g] = 0  # the pose below is used (see chip_xml)
            m.geom_pos[g] = (b * v, a * u, h * (u * u - v * v))
            m.geom_size[g] = (0.55 * b * dv, 0.55 * a * du, CHIP_THICKNESS / 2)
            n = np.array([2 * h * v / b, -2 * h * u / a, 1.0])
            m.geom_quat[g] = _quat_z_to(n / np.linalg.norm(n))
            m.geom_rgba[g] = CHIP_RGBA
        for g, sign, p0 in zip(self.cap_geoms, (-1, 1), self._cap_pos0):
            m.geom_pos[g] = p0 + (0.0, sign * (sc.length / 2 - CAP_NOMINAL[0]), h - CAP_NOMINAL[1])
            m.geom_rgba[g] = CHIP_RGBA
        m.geom_rgba[self.core_geom] = CHIP_RGBA
        m.jnt_stiffness[self.flex_joint] = sc.stiffness

    def grasp_compliance(self) -> float:
        """m/N: width command below the chip's length per newton of grip, without the chip's own
        1/stiffness: the width servo and both gel contacts in series. A fit on privileged grasps
        gives 1.884 mm/N and slope 1.00 on 1/k, against 1.879 mm/N from this formula (kp 2000)."""
        return 1.0 / self.config.gripper_kp + 2.0 / GEL_STIFFNESS

    def demo_proxy(self) -> float:
        """The demonstrations' mean force proxy for this env's GelSight image size."""
        return float(self._demo_proxy)

    def _observation(self):
        obs = super()._observation()
        if self.config.render:
            proxies = [
                float(tactile.force_proxy(obs[f"gel_{s}_rgb"], self.gel_models[s].background))
                for s in ("left", "right")
            ]
            self._proxy = float(np.mean(proxies))
        else:  # no images: the proxy is replaced by the force relative to the demonstrations' target
            self._proxy = float(np.mean(self.chip_forces())) / TARGET_FORCE * self.demo_proxy()
        return obs

    def chip_forces(self) -> tuple[float, float]:
        """Normal force (N) of the chip on the left and right pads."""
        return tuple(self.pad_normal_force(s, CHIP_BODIES) for s in ("left", "right"))

    def after_control_step(self) -> None:
        if self.tracker is None or self.tracker.broken:
            return
        if max(self.chip_forces()) > BREAK_FORCE:
            self.break_chip()

    def break_chip(self) -> None:
        """The chip cracks: it darkens and its halves give way (the spring almost vanishes)."""
        m = self.model
        for g in (*self.facet_geoms, *self.cap_geoms, self.core_geom):
            m.geom_rgba[g] = BROKEN_RGBA
        m.jnt_stiffness[self.flex_joint] = 0.02 * self.scenario.stiffness
        self.tracker.broken = True

    def task_info(self) -> dict[str, Any]:
        tr, sc = self.tracker, self.scenario
        if tr is None:
            return {}
        forces = self.chip_forces()
        pos = self.data.xpos[self.chip_body].copy()
        speed = float(
            np.linalg.norm(
                self.data.qvel[self.model.jnt_dofadr[self.model.body_jntadr[self.chip_body]] :][:3]
            )
        )
        last = self._step_count >= self.config.max_episode_steps
        if self._step_count > 0:
            tr.update(
                forces,
                self._proxy,
                pos,
                speed,
                STAND_TOP + 0.0008,
                float(self.data.ctrl[self.width_act]),
                last,
            )
        return {
            "scenario": sc.to_dict(),
            "chip_force_left": forces[0],
            "chip_force_right": forces[1],
            "chip_pos": pos,
            "chip_broken": tr.broken,
            "chip_lifted": tr.lifted,
            "force_proxy": self._proxy,
            "peak_force_proxy": tr.peak_proxy,
            "peak_force": tr.peak_force,
            "relative_force": tr.relative_force(),
            "done": tr.done,
            "success": tr.success,
            "failure_mode": tr.failure_mode,
        }

    def task_terminated(self, info: dict[str, Any]) -> bool:
        return bool(info.get("done", False))

    def task_reward(self, info: dict[str, Any]) -> float:
        return float(info.get("success", False))


from gelfusion.sim.tasks.chip_pick_expert import Expert  # noqa: E402  (the module's expert)

__all__ = [
    "ChipPickEnv",
    "Expert",
    "FAILURE_MODES",
    "MAX_STEPS",
    "Scenario",
    "test_scenarios",
    "train_scenarios",
]
