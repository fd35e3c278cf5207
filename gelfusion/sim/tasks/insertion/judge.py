"""Success and failure of a peg insertion, as a pure function of the state after each control step.

- success: the peg's tip 2 cm down the round hole, upright, released (pads open, no contact);
- `continuous_collision`: peg-box force above 3 N for more than 0.25 s, or one impact above 30 N
  (this also fails a forceful insertion that ends in the hole, as the paper counts it);
- `transition_collision`: the gripper touches the box, or the peg does more than 1 cm from the hole;
- `wrong_hole`: the peg touches or enters the square or triangular hole;
- `grasp_failure`: the peg tips over, or is out of hand outside the hole after being lifted, or
  was never lifted when time runs out. A timeout after lifting has failure_mode None.
Phases (the paper's): grasp, transport, align, insert, release.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from gelfusion.sim.contract import Outcome, get_task
from gelfusion.sim.tasks.insertion.scenarios import Scenario
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, CLEARANCE, PEG_RADIUS, hole_centres

SPEC = get_task("insertion")
FAILURE_MODES = SPEC.failure_modes
PHASES = SPEC.phases
INSERT_DEPTH = 0.02  # the peg's tip this far below the top surface counts as inserted
TOUCH_FORCE = 1.0  # N: peg-box or gripper-box contact counts as a touch above this
FORCE_LIMIT = 3.0  # N: pressing harder than this ...
FORCE_LIMIT_TIME = 0.25  # s: ... for longer than this is a continuous collision (gel damage)
DAMAGE_FORCE = 30.0  # N: a single impact above this is one too
ALIGN_ZONE = 0.010  # m: box contact with the peg this close to the hole is alignment contact
TILT_LIMIT = np.deg2rad(30.0)  # peg tipped over or twisted out of the grasp
DROP_STEPS = 5  # control steps the lifted peg may be out of hand outside the hole
# What the peg's state is called at each moment, and the phase of PHASES it stands for.
CURRENT_PHASE = {
    "grasp": "grasp",
    "transport": "transport",
    "align": "align",
    "inserted": "insert",
    "released": "release",
}


@dataclass(frozen=True)
class PegState:
    """What the judge reads after one control step (privileged simulator state)."""

    peg_tip: np.ndarray  # (3,) world position of the peg's lower end
    peg_axis: np.ndarray  # (3,) unit vector along the peg, tip to top
    held: bool  # both gel pads touch the peg
    peg_box_force: float  # N, largest total normal force between peg and box during the step
    time_over_limit: float  # s, time within the step that force was above FORCE_LIMIT
    gripper_box_force: float  # N, largest force between any gripper geom and the box
    gripper_width: float  # m
    last_step: bool = False  # the episode's step limit is reached


@dataclass(frozen=True, eq=False)
class InsertionProgress:
    """The episode so far: the holes (fixed per episode) and what the peg has done."""

    target: np.ndarray  # (2,) world xy of the round hole
    distractors: dict[str, np.ndarray] = field(default_factory=dict)
    lifted: bool = False
    touched: bool = False  # the peg touched the box near the hole before going in
    over_limit_s: float = 0.0
    out_of_hand: int = 0
    peak_force: float = 0.0
    outcome: Outcome = Outcome(phase=PHASES[0])

    @classmethod
    def start(cls, scenario: Scenario) -> InsertionProgress:
        holes = hole_centres(scenario.box_xy, scenario.box_yaw)
        return cls(target=holes.pop("round"), distractors=holes)

    def inserted(self, s: PegState) -> bool:
        off = float(np.linalg.norm(s.peg_tip[:2] - self.target))
        tilt = float(np.arccos(np.clip(s.peg_axis[2], -1, 1)))
        return off < CLEARANCE + 0.001 and s.peg_tip[2] < BOX_TOP - INSERT_DEPTH and tilt < 0.2

    def current_phase(self, s: PegState) -> str:
        """Where the peg is now: grasp, transport, align, inserted or released."""
        if self.inserted(s):
            return "released" if not s.held else "inserted"
        if not self.lifted:
            return "grasp"
        return "align" if np.linalg.norm(s.peg_tip[:2] - self.target) < 0.03 else "transport"

    def report(self, s: PegState) -> dict:
        """The progress entries of `info`."""
        return {
            "phase": self.current_phase(s),
            "lifted": self.lifted,
            "touched_box": self.touched,
            "inserted": self.inserted(s),
            "peak_force": self.peak_force,
            "over_limit_s": self.over_limit_s,
            "hole_offset": float(np.linalg.norm(s.peg_tip[:2] - self.target)),
        }


def _at_distractor(p: InsertionProgress, tip: np.ndarray) -> bool:
    return any(np.linalg.norm(tip[:2] - c) < 0.012 for c in p.distractors.values())


def judge(p: InsertionProgress, s: PegState) -> InsertionProgress:
    """The progress after one control step; unchanged once done."""
    if p.outcome.done:
        return p
    tilt = float(np.arccos(np.clip(s.peg_axis[2], -1, 1)))
    p = replace(
        p,
        peak_force=max(p.peak_force, s.peg_box_force),
        over_limit_s=p.over_limit_s + s.time_over_limit if s.time_over_limit > 0 else 0.0,
        lifted=p.lifted or bool(s.held and s.peg_tip[2] > 0.02),
    )
    inserted = p.inserted(s)
    near_hole = np.linalg.norm(s.peg_tip[:2] - p.target) < ALIGN_ZONE
    if s.peg_box_force > TOUCH_FORCE and near_hole and not inserted:
        p = replace(p, touched=True)
    now = CURRENT_PHASE[p.current_phase(s)]
    phase = PHASES[max(PHASES.index(p.outcome.phase), PHASES.index(now))]

    def fail(mode: str) -> InsertionProgress:
        return replace(p, outcome=Outcome(True, False, mode, phase))

    if s.gripper_box_force > TOUCH_FORCE:
        return fail("transition_collision")
    if _at_distractor(p, s.peg_tip) and (
        s.peg_box_force > TOUCH_FORCE or s.peg_tip[2] < BOX_TOP - 0.003
    ):
        return fail("wrong_hole")
    if s.peg_box_force > DAMAGE_FORCE or p.over_limit_s > FORCE_LIMIT_TIME:
        return fail("continuous_collision")
    if s.peg_box_force > TOUCH_FORCE and not near_hole and not inserted:
        return fail("transition_collision")
    if tilt > TILT_LIMIT and not inserted:
        return fail("grasp_failure")
    p = replace(p, out_of_hand=p.out_of_hand + 1 if p.lifted and not s.held and not inserted else 0)
    if p.out_of_hand >= DROP_STEPS:
        return fail("grasp_failure")
    if inserted and not s.held and s.gripper_width > 2 * PEG_RADIUS + 0.004:
        return replace(p, outcome=Outcome(True, True, None, PHASES[-1]))
    if s.last_step:
        return replace(
            p, outcome=Outcome(True, False, None if p.lifted else "grasp_failure", phase)
        )
    return replace(p, outcome=Outcome(phase=phase))
