"""Peg insertion (paper Sec. 4.2, Appendix C.2): grasp a peg, carry it to a puzzle box, insert it.

The box has a round target hole (1.5 mm radial clearance) and square and triangular distractor
holes the peg also fits into; its pose follows the paper's Table 2. The peg (20 mm, 8 cm long) is
held lightly by its upper end, which lies inside the pads' view. In the final phase the gripper
and the peg hide the hole from the wrist camera, so the last millimetres of misalignment show up
only as contact: a peg landing on the rim is pushed up and slides in the gel (its end moves in
the GelSight image) while the camera sees nothing change until the slip is centimetre-sized.

Outcomes (`InsertionJudge`, on privileged state after every control step):
- success: the peg's tip 2 cm down the round hole, upright, released (pads open, no contact);
- `continuous_collision`: peg-box force above 3 N for more than 0.25 s, or one impact above 30 N
  (this also fails a forceful insertion that ends in the hole, as the paper counts it);
- `transition_collision`: the gripper touches the box, or the peg does more than 1 cm from the hole;
- `wrong_hole`: the peg touches or enters the square or triangular hole;
- `grasp_failure`: the peg tips over, or is out of hand outside the hole after being lifted, or
  was never lifted when time runs out. A timeout after lifting has failure_mode None.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from gelfusion.errors import SimError
from gelfusion.sim.env import GelSightGripperEnv

# --- geometry (metres, world frame; z up, the table at z = 0, the "robot base" at the origin) ---
PEG_RADIUS = 0.010
PEG_HALF_LENGTH = 0.040
PEG_MASS = 0.03
HOLE_INRADIUS = 0.0115  # round hole, a 16-gon: 1.5 mm radial clearance on its flats
CLEARANCE = HOLE_INRADIUS - PEG_RADIUS
BOX_HALF = 0.08  # the box is 16 x 16 cm
BOX_TOP = 0.06  # height of the top surface
PLATE_HALF_THICK = 0.015  # the holes are 3 cm deep (the plate), a solid block under it
CELL_HALF = 0.04  # the top is 2 x 2 cells, three of them with a hole
HOLES = {  # box-local cell centre, polygon (sides, inradius, rotation), frame half-size
    "round": ((-0.04, -0.04), (16, HOLE_INRADIUS, np.pi / 16), 0.020),
    "square": ((0.04, -0.04), (4, 0.0125, np.pi / 4), 0.0155),
    "triangle": ((-0.04, 0.04), (3, 0.0125, np.pi / 2), 0.027),
}
SOLID_CELL = (0.04, 0.04)
BOX_CORNER = 0.25  # Table 2: the box sits at (+-25 cm, +-25 cm)
PEG_FIXED_RADIUS = 0.15  # test set: the peg 15 cm from the base at -60, 0, +60 degrees
PEG_MAX_RADIUS = 0.20  # "within 25 cm of the base", kept off the box corners

# --- task thresholds ---
INSERT_DEPTH = 0.02  # the peg's tip this far below the top surface counts as inserted
TOUCH_FORCE = 1.0  # N: peg-box or gripper-box contact counts as a touch above this
FORCE_LIMIT = 3.0  # N: pressing harder than this ...
FORCE_LIMIT_TIME = 0.25  # s: ... for longer than this is a continuous collision (gel damage)
DAMAGE_FORCE = 30.0  # N: a single impact above this is one too
ALIGN_ZONE = 0.010  # m: box contact with the peg this close to the hole is alignment contact
TILT_LIMIT = np.deg2rad(30.0)  # peg tipped over or twisted out of the grasp
DROP_STEPS = 5  # control steps the lifted peg may be out of hand outside the hole

FAILURE_MODES = ("transition_collision", "continuous_collision", "grasp_failure", "wrong_hole")
CONTROL_HZ = 10
MAX_STEPS = 150


# ----------------------------------------------------------------------------------------------
# scene: the puzzle box from box geoms, the peg a cylinder
# ----------------------------------------------------------------------------------------------
def regular_polygon(sides: int, inradius: float, rotation: float = 0.0) -> np.ndarray:
    """(sides, 2) counter-clockwise vertices of a regular polygon centred at the origin."""
    circumradius = inradius / np.cos(np.pi / sides)
    angles = rotation + np.arange(sides) * 2 * np.pi / sides
    return np.stack([circumradius * np.cos(angles), circumradius * np.sin(angles)], axis=1)


def holed_cell(
    polygon: np.ndarray, frame_half: float
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Boxes (centre xy, half sizes xy, yaw) that tile a square cell minus a convex polygonal hole.

    MuJoCo collides convex geoms only, so the plate is built as a square frame around the hole
    plus, per polygon edge, slabs whose inner face lies on the edge: the union of the edges'
    outer half-planes is exactly the outside of a convex polygon. Slabs are split along the edge
    until none pokes out of the cell (so no slab can reach into a neighbouring hole).
    """
    h, a = CELL_HALF, frame_half
    w = (h - a) / 2
    boxes = [
        (np.array([0.0, a + w]), np.array([h, w]), 0.0),
        (np.array([0.0, -a - w]), np.array([h, w]), 0.0),
        (np.array([a + w, 0.0]), np.array([w, a]), 0.0),
        (np.array([-a - w, 0.0]), np.array([w, a]), 0.0),
    ]
    depth_samples = np.linspace(0.0, 3.0 * a, 300)
    for p, q in zip(polygon, np.roll(polygon, -1, axis=0)):
        tangent = (q - p) / np.linalg.norm(q - p)
        normal = np.array([tangent[1], -tangent[0]])  # outward for a counter-clockwise polygon
        offset = float(normal @ p)
        corners = np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
        along = corners @ tangent
        for pieces in range(1, 16):
            slabs, inside_cell = [], True
            cuts = np.linspace(along.min(), along.max(), pieces + 1)
            for u0, u1 in zip(cuts[:-1], cuts[1:]):
                # how far the inner square reaches beyond the edge line within this strip
                u = np.linspace(u0, u1, 9)[:, None, None]
                pts = tangent * u + normal * (offset + depth_samples[None, :, None])
                reach = depth_samples[np.all(np.abs(pts) <= a + 1e-12, axis=-1).any(axis=0)]
                if reach.size == 0:
                    continue
                depth = float(reach.max()) + 1e-3
                centre = tangent * (u0 + u1) / 2 + normal * (offset + depth / 2)
                half = np.array([(u1 - u0) / 2 + 5e-4, depth / 2])
                for su in (-1, 1):
                    for sv in (-1, 1):
                        corner = centre + tangent * su * half[0] + normal * sv * half[1]
                        inside_cell &= bool(np.all(np.abs(corner) <= h))
                slabs.append((centre, half, float(np.arctan2(tangent[1], tangent[0]))))
            if inside_cell:
                break
        boxes.extend(slabs)
    return boxes


def puzzle_box_geoms() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """All top-plate boxes of the puzzle box in its own frame: (centre xy, half sizes xy, yaw)."""
    geoms = [(np.array(SOLID_CELL), np.array([CELL_HALF, CELL_HALF]), 0.0)]
    for centre, (sides, inradius, rotation), frame_half in HOLES.values():
        for c, half, yaw in holed_cell(regular_polygon(sides, inradius, rotation), frame_half):
            geoms.append((c + np.asarray(centre), half, yaw))
    return geoms


_BOX_XML: str | None = None


def puzzle_box_xml(name: str = "puzzle_box") -> str:
    """MJCF <body> of the box (a mocap body, so each reset can move it) and its geoms."""
    global _BOX_XML
    if _BOX_XML is None:
        z = BOX_TOP - PLATE_HALF_THICK
        base_half = (BOX_TOP - 2 * PLATE_HALF_THICK) / 2
        attrs = 'class="puzzle_box"'
        lines = [
            f'<geom name="{name}_base" {attrs} type="box" pos="0 0 {base_half:.5f}" '
            f'size="{BOX_HALF} {BOX_HALF} {base_half:.5f}" rgba="0.18 0.14 0.10 1"/>'
        ]
        for i, (c, half, yaw) in enumerate(puzzle_box_geoms()):
            lines.append(
                f'<geom name="{name}_top{i}" {attrs} type="box" pos="{c[0]:.6f} {c[1]:.6f} {z:.5f}" '
                f'size="{half[0]:.6f} {half[1]:.6f} {PLATE_HALF_THICK}" '
                f'quat="{np.cos(yaw / 2):.8f} 0 0 {np.sin(yaw / 2):.8f}"/>'
            )
        _BOX_XML = "\n".join(lines)
    return f'<body name="{name}" mocap="true" pos="0.25 0.25 0">\n{_BOX_XML}\n</body>'


def peg_xml(name: str = "peg") -> str:
    """MJCF <body> of the peg: a free cylinder standing on the table."""
    return (
        f'<body name="{name}" pos="0.15 0 {PEG_HALF_LENGTH}"><freejoint name="{name}_free"/>'
        f'<geom name="{name}" type="cylinder" size="{PEG_RADIUS} {PEG_HALF_LENGTH}" '
        f'mass="{PEG_MASS}" friction="0.3 0.005 0.0001" solref="0.004 1" condim="3" '
        'rgba="0.15 0.35 0.8 1"/></body>'
    )


BOX_DEFAULT_XML = (
    '<default class="puzzle_box"><geom contype="1" conaffinity="1" friction="0.3 0.005 0.0001" '
    'solref="0.004 1" condim="3" rgba="0.78 0.62 0.42 1"/></default>'
)


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def hole_centres(box_xy, box_yaw: float) -> dict[str, np.ndarray]:
    """World xy of each hole's centre for a box at `box_xy` turned by `box_yaw`."""
    rot = yaw_matrix(box_yaw)
    return {k: np.asarray(box_xy) + rot @ np.asarray(v[0]) for k, v in HOLES.items()}


# ----------------------------------------------------------------------------------------------
# scenarios: Table 2 for training, the paper's 12 fixed + 8 random for testing
# ----------------------------------------------------------------------------------------------
TABLE2 = {  # rotation (deg) -> box centre (m), 10 demonstrations each, plus 10 "any"
    0: (-BOX_CORNER, -BOX_CORNER),
    90: (BOX_CORNER, -BOX_CORNER),
    180: (-BOX_CORNER, BOX_CORNER),
    270: (BOX_CORNER, BOX_CORNER),
}
CONTACT_FRACTION = 1 / 3  # the paper's data: 67% visual alignment, 33% contact-corrected


@dataclass
class Scenario:
    """One insertion episode. `align_error` is the expert's coarse visual hole-estimate error.

    It decides whether the scripted expert's visual alignment is good enough (a few tenths of a
    millimetre) or lands the peg on the rim (2.5-5 mm) and needs contact-triggered correction,
    so that scenario sets reproduce the paper's 67 / 33 mix. The policy never sees it.
    """

    seed: int
    category: str  # "rot0" .. "rot270", "random" (training); "fixed", "random" (test)
    peg_xy: tuple[float, float]
    box_xy: tuple[float, float]
    box_yaw: float  # rad
    align_error: tuple[float, float] = (0.0, 0.0)
    contact_corrected: bool = False  # the expert is expected to touch the box before the hole
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _align_error(rng: np.random.Generator, contact: bool) -> tuple[float, float]:
    magnitude = rng.uniform(0.0025, 0.005) if contact else rng.uniform(0.0, 0.0008)
    angle = rng.uniform(0, 2 * np.pi)
    return (float(magnitude * np.cos(angle)), float(magnitude * np.sin(angle)))


def _box_clear_of(peg_xy, box_xy, margin: float = 0.04) -> bool:
    return float(np.linalg.norm(np.subtract(peg_xy, box_xy))) > BOX_HALF * np.sqrt(2) + margin


def _random_peg(rng: np.random.Generator) -> tuple[float, float]:
    r = np.sqrt(rng.uniform(0.05**2, PEG_MAX_RADIUS**2))
    a = rng.uniform(-np.pi, np.pi)
    return (float(r * np.cos(a)), float(r * np.sin(a)))


def _sample(rng: np.random.Generator, seed: int, category: str, contact: bool) -> Scenario:
    """A scenario of one Table 2 row ("rot0".."rot270" with 1 cm placement jitter, or "random")."""
    while True:
        peg = _random_peg(rng)
        if category == "random":
            box = tuple(float(v) for v in rng.uniform(-BOX_CORNER, BOX_CORNER, size=2))
            yaw = float(rng.uniform(0, 2 * np.pi))
        else:
            rot = int(category[3:])
            box = tuple(float(v + rng.uniform(-0.01, 0.01)) for v in TABLE2[rot])
            yaw = float(np.deg2rad(rot + rng.uniform(-3, 3)))
        if _box_clear_of(peg, box):
            break
    return Scenario(seed, category, peg, box, yaw, _align_error(rng, contact), contact)


def train_scenarios(n: int = 50, seed: int = 0) -> list[Scenario]:
    """Demonstration scenarios with the paper's Table 2 mix (a fifth per row) and 1/3 contact."""
    rng = np.random.default_rng(seed)
    rows = [f"rot{r}" for r in TABLE2] + ["random"]
    categories = [rows[i * len(rows) // n] for i in range(n)]
    n_contact = int(round(n * CONTACT_FRACTION))
    contact = np.zeros(n, dtype=bool)
    contact[rng.permutation(n)[:n_contact]] = True
    return [_sample(rng, seed * 100_003 + i, categories[i], bool(contact[i])) for i in range(n)]


def test_scenarios() -> list[Scenario]:
    """The paper's 20 evaluation trials: 12 fixed (peg at +60/0/-60 degrees, 15 cm from the base
    x box at its Table 2 corner, turned 0/90/180/270) and 8 random within the data distribution.
    Every third trial has a contact-level expert alignment error (6 of 20)."""
    rng = np.random.default_rng(2025)
    out = []
    for i, (peg_deg, rot) in enumerate((a, r) for a in (60, 0, -60) for r in TABLE2):
        peg = PEG_FIXED_RADIUS * np.array(
            [np.cos(np.deg2rad(peg_deg)), np.sin(np.deg2rad(peg_deg))]
        )
        contact = i % 3 == 2
        out.append(
            Scenario(
                seed=10_000 + i,
                category="fixed",
                peg_xy=(float(peg[0]), float(peg[1])),
                box_xy=TABLE2[rot],
                box_yaw=float(np.deg2rad(rot)),
                align_error=_align_error(rng, contact),
                contact_corrected=contact,
                params={"peg_angle_deg": peg_deg, "box_rotation_deg": rot},
            )
        )
    for j in range(8):
        i = 12 + j
        out.append(_sample(rng, 10_000 + i, "random", i % 3 == 2))
    return out


def sample_scenario(seed: int) -> Scenario:
    """The scenario `reset(seed=s)` plays without one: a Table 2 row and the 1/3 contact mix."""
    rng = np.random.default_rng(seed)
    rows = [f"rot{r}" for r in TABLE2] + ["random"]
    category = rows[int(rng.integers(len(rows)))]
    return _sample(rng, seed, category, bool(rng.random() < CONTACT_FRACTION))


# ----------------------------------------------------------------------------------------------
# success and failure on plain state (so the rules can be tested without physics)
# ----------------------------------------------------------------------------------------------
@dataclass
class PegState:
    """What the judge reads after one control step (privileged simulator state)."""

    peg_tip: np.ndarray  # (3,) world position of the peg's lower end
    peg_axis: np.ndarray  # (3,) unit vector along the peg, tip to top
    held: bool  # both gel pads touch the peg
    peg_box_force: float  # N, largest total normal force between peg and box during the step
    time_over_limit: float  # s, time within the step that force was above FORCE_LIMIT
    gripper_box_force: float  # N, largest force between any gripper geom and the box
    gripper_width: float  # m


class InsertionJudge:
    """Tracks the episode's phase and decides success or the failure mode, step by step."""

    def __init__(self, scenario: Scenario):
        holes = hole_centres(scenario.box_xy, scenario.box_yaw)
        self.target = holes.pop("round")
        self.distractors = holes
        self.reset()

    def reset(self) -> None:
        self.lifted = False
        self.touched = False  # peg touched the box near the hole before going in
        self.over_limit_s = 0.0
        self.out_of_hand = 0
        self.peak_force = 0.0
        self.done = False
        self.success = False
        self.failure_mode: str | None = None

    def inserted(self, s: PegState) -> bool:
        off = float(np.linalg.norm(s.peg_tip[:2] - self.target))
        tilt = float(np.arccos(np.clip(s.peg_axis[2], -1, 1)))
        return off < CLEARANCE + 0.001 and s.peg_tip[2] < BOX_TOP - INSERT_DEPTH and tilt < 0.2

    def _at_distractor(self, tip: np.ndarray) -> bool:
        return any(np.linalg.norm(tip[:2] - c) < 0.012 for c in self.distractors.values())

    def update(self, s: PegState, truncated: bool = False) -> dict:
        """Advance one control step; returns the progress dict for `info`."""
        if not self.done:
            self._judge(s, truncated)
        return {
            "phase": self.phase(s),
            "lifted": self.lifted,
            "touched_box": self.touched,
            "inserted": self.inserted(s),
            "peak_force": self.peak_force,
            "over_limit_s": self.over_limit_s,
            "hole_offset": float(np.linalg.norm(s.peg_tip[:2] - self.target)),
        }

    def phase(self, s: PegState) -> str:
        if self.inserted(s):
            return "released" if not s.held else "inserted"
        if not self.lifted:
            return "grasp"
        return "align" if np.linalg.norm(s.peg_tip[:2] - self.target) < 0.03 else "transport"

    def _fail(self, mode: str) -> None:
        self.done, self.failure_mode = True, mode

    def _judge(self, s: PegState, truncated: bool) -> None:
        tilt = float(np.arccos(np.clip(s.peg_axis[2], -1, 1)))
        self.peak_force = max(self.peak_force, s.peg_box_force)
        self.over_limit_s = self.over_limit_s + s.time_over_limit if s.time_over_limit > 0 else 0.0
        if s.held and s.peg_tip[2] > 0.02:
            self.lifted = True
        inserted = self.inserted(s)
        near_hole = np.linalg.norm(s.peg_tip[:2] - self.target) < ALIGN_ZONE
        if s.peg_box_force > TOUCH_FORCE and near_hole and not inserted:
            self.touched = True
        if s.gripper_box_force > TOUCH_FORCE:
            return self._fail("transition_collision")
        if self._at_distractor(s.peg_tip) and (
            s.peg_box_force > TOUCH_FORCE or s.peg_tip[2] < BOX_TOP - 0.003
        ):
            return self._fail("wrong_hole")
        if s.peg_box_force > DAMAGE_FORCE or self.over_limit_s > FORCE_LIMIT_TIME:
            return self._fail("continuous_collision")
        if s.peg_box_force > TOUCH_FORCE and not near_hole and not inserted:
            return self._fail("transition_collision")
        if tilt > TILT_LIMIT and not inserted:
            return self._fail("grasp_failure")
        self.out_of_hand = (
            self.out_of_hand + 1 if self.lifted and not s.held and not inserted else 0
        )
        if self.out_of_hand >= DROP_STEPS:
            return self._fail("grasp_failure")
        if inserted and not s.held and s.gripper_width > 2 * PEG_RADIUS + 0.004:
            self.done, self.success = True, True
            return None
        if truncated:
            self.done = True
            self.failure_mode = None if self.lifted else "grasp_failure"
        return None


# ----------------------------------------------------------------------------------------------
# the environment
# ----------------------------------------------------------------------------------------------
GRIPPER_BODIES = ("gripper", "left_finger", "right_finger")
HOLD_FORCE = 0.2  # N on each pad from the peg counts as held


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class InsertionEnv(GelSightGripperEnv):
    """Peg insertion on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "insertion"
    default_max_steps = MAX_STEPS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.box_mocap = self.model.body_mocapid[self.body_id("puzzle_box")]
        self.scenario: Scenario | None = None
        self.judge: InsertionJudge | None = None
        self._progress: dict = {}
        self._pending: Scenario | None = None

    # --- hooks
    def scene_fragments(self) -> dict[str, str]:
        return {"default": BOX_DEFAULT_XML, "worldbody": puzzle_box_xml() + "\n" + peg_xml()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._pending = (options or {}).get("scenario")
        if self._pending is not None and not isinstance(self._pending, Scenario):
            raise SimError(
                f"InsertionEnv.reset: options['scenario'] must be a Scenario, got {type(self._pending).__name__}"
            )
        if seed is None and self._pending is not None:
            seed = self._pending.seed
        return super().reset(seed=seed, options=options)

    def randomize(self, rng: np.random.Generator) -> None:
        sc = self._pending or sample_scenario(int(rng.integers(2**31)))
        self.scenario, self._pending = sc, None
        self.data.mocap_pos[self.box_mocap] = (*sc.box_xy, 0.0)
        self.data.mocap_quat[self.box_mocap] = _yaw_quat(sc.box_yaw)
        self.set_free_body_pose("peg", (*sc.peg_xy, PEG_HALF_LENGTH + 1e-4))
        self.judge = InsertionJudge(sc)
        self._progress = {}

    def after_control_step(self) -> None:
        truncated = self._step_count >= self.config.max_episode_steps
        self._progress = self.judge.update(self.peg_state(), truncated=truncated)

    def task_info(self) -> dict:
        s = self.peg_state()
        info = {
            "scenario": self.scenario,
            "peg_tip": s.peg_tip,
            "peg_axis": s.peg_axis,
            "peg_box_force": s.peg_box_force,
            "gripper_box_force": s.gripper_box_force,
            "held": s.held,
            "target_hole": self.judge.target.copy(),
            "progress": self._progress or self._initial_progress(s),
        }
        if self.judge.done:
            info["success"] = self.judge.success
            info["failure_mode"] = self.judge.failure_mode
        return info

    def _initial_progress(self, s: PegState) -> dict:
        return {
            "phase": self.judge.phase(s),
            "lifted": False,
            "touched_box": False,
            "inserted": False,
            "peak_force": 0.0,
            "over_limit_s": 0.0,
            "hole_offset": float(np.linalg.norm(s.peg_tip[:2] - self.judge.target)),
        }

    def task_reward(self, info: dict) -> float:
        return float(info.get("success", False))

    def task_terminated(self, info: dict) -> bool:
        return bool(self.judge.done and (self.judge.success or self.judge.failure_mode is not None))

    # --- privileged state
    def peg_state(self) -> PegState:
        pos, R = self.body_pose("peg")
        axis = R[:, 2]
        force = self.contact_force("peg", "puzzle_box")
        held = all(self.pad_normal_force(side, ("peg",)) > HOLD_FORCE for side in ("left", "right"))
        return PegState(
            peg_tip=pos - axis * PEG_HALF_LENGTH,
            peg_axis=axis,
            held=held,
            peg_box_force=force,
            time_over_limit=1.0 / self.config.control_hz if force > FORCE_LIMIT else 0.0,
            gripper_box_force=sum(self.contact_force(b, "puzzle_box") for b in GRIPPER_BODIES),
            gripper_width=self.gripper_width(),
        )


from gelfusion.sim.tasks.insertion_expert import Expert  # noqa: E402  (the module's expert)

__all__ = [
    "CLEARANCE",
    "FAILURE_MODES",
    "MAX_STEPS",
    "Expert",
    "InsertionEnv",
    "InsertionJudge",
    "PegState",
    "Scenario",
    "sample_scenario",
    "test_scenarios",
    "train_scenarios",
]
