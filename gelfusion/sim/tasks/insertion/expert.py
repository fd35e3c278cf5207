"""Scripted insertion demonstrator: visual coarse alignment, then contact-triggered fine alignment.

It plays the paper's strategy (Appendix C.2): grasp the peg, carry it over the round hole where
a camera would place it (the scenario's `align_error` is the visual estimate's error), bring the
peg's tip over that estimate, lower it slowly without stopping once the arm is over it and, if the
peg lands on the rim instead of dropping in, lift off, shift onto the hole and lower again. The
shift uses the true hole pose: the offset a real GelSight reveals through the peg's tilt and
shear in the grasp.

The contact signal: with `privileged_contact=True` it is the simulator's peg-box force (> 0.8 N),
so the expert backs off within one control step, or, with `rim_dwell=k`, after holding the press
for k control steps: a demonstrator whose touch takes a few frames to register (a person reading a
GelSight image), so a held press on the rim is in the data with the recovery that follows it.
With False it is what the wrist camera can see: the peg sliding up between the fingers by 5 mm,
which takes a push above the task's force limit for longer than it allows
(`continuous_collision`), as the paper's vision-only policy did.

With `grasp_miss=m` its descent onto the peg aims at a point up to m beside it (uniform over the
disc); settled there at the grasp height, it slides onto the peg, settles again and closes: the
correction a policy that sets down beside the peg has to make, which a demonstrator that always
lands on the peg never shows.

With `grasp_offset=m` it closes up to m beside the peg's centre (uniform over the disc): the
fingers centre the peg across the pads but not along them, so the carried peg sits up to m off
the TCP, as in a learned policy's grasps, and the expert's hand-eye offset (measured once lifted)
brings its tip over the hole all the same. A policy has to read that offset from the gel images
(where the peg presses the pads) or the wrist camera.

With `hole_miss=m` its carry and the lowering aim the peg's tip at a point up to m beside the
hole (uniform over the disc); lowered there, 12 mm above the box, it slides the tip over its hole
estimate at 3 mm per control step ("shift") and goes on as before: a coarse carry, then the
correction a camera close to the hole allows. Without it the carry ends within a few millimetres
of the hole, so the wrist camera sees the peg beside the hole almost only in passing (`gelfusion
pretrain --hole-miss`).
"""

from __future__ import annotations

import numpy as np

from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks.insertion.judge import INSERT_DEPTH
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, PEG_HALF_LENGTH

OPEN_WIDTH = 0.045
CLOSE_WIDTH = 0.0175  # a light grip (~1.5 N per pad): pushed on the rim, the peg slides in the gel
GRASP_BELOW_TOP = 0.008  # TCP this far below the peg's top: its end lies inside the pads' view
FAST, SLOW, INSERT_STEP = 0.04, 0.02, 0.0015  # m per control step
ALIGN_TOL = 0.001  # m: the arm this close (xy) to its target over the hole estimate comes down
TOUCH_DETECT = 0.8  # N of peg-box force: the privileged contact signal
VISIBLE_SLIP = 0.005  # m the peg must slide in the grasp before the wrist camera can tell
RIM_PRESS = 0.001  # m the target stays below the TCP while the expert holds the peg on the rim
HOVER = 0.04  # the peg's tip this far above the box top while carried
RELEASE_STEPS, CLOSE_STEPS = 4, 5
TAKEOVER_SLIDE = 0.006  # m: a taken-over grasp this close slides onto the peg at its height
CENTRE_STEP = 0.003  # m per control step: the slide onto the peg at the grasp height
# m: inside the open fingers' clearance on either side of the peg (OPEN_WIDTH / 2 - PEG_RADIUS =
# 12.5 mm); at 12 mm the expert still succeeds on 16 of 16 training scenarios
MAX_GRASP_MISS = 0.012
# m: closed this far along the pads from the peg's centre, the expert inserts 16 of 16 training
# scenarios, the carried tip up to 6.5 mm off the TCP
MAX_GRASP_OFFSET = 0.006
# m: the round hole's cell reaches 40 mm from its centre to the box's edge; a miss up to 30 mm
# keeps the lowered tip over the cell, away from the distractor holes 80 mm off
MAX_HOLE_MISS = 0.03


def _in_disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A point uniform over the disc of `radius` around the origin: (2,)."""
    r, a = radius * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
    return r * np.array([np.cos(a), np.sin(a)])


class Expert:
    """`act(obs, info) -> (10,)` absolute action; reads privileged state through `env.unwrapped`."""

    # Where an offset of the executed TCP cannot wreck the episode (`gelfusion collect
    # --dart-noise`): above the peg while the target moves onto it, and carrying it 4 cm above the
    # box. Not while the arm settles at the grasp height ("settle"): the close waits for it, so a
    # burst there hides when the close comes. With bursts in the settle too, a policy's chunks put
    # the close anywhere from the next step to beyond the chunk at every settling frame
    # (results/insertion/investigation.md, section 13) and it closes early.
    FREE_SPACE_PHASES = frozenset({"approach", "descend", "transport"})
    # With `dart_over_hole`, also while the carried peg is brought down over the hole and its tip
    # put over the estimate ("lower", "shift", "align": the tip 4-12 mm above the box top),
    # sideways only (a burst down would press the peg on the box). The demonstrations show the tip
    # brought back over the hole from beside it, wherever it sits in the hand: without them the
    # TCP's offset from the hole and the in-hand offset touch reads go together over the hole
    # (correlation 0.71 on 200 demonstrations, 0.51 with them; results/insertion/investigation.md,
    # section 30, where a head trained on them reads 4x more of the in-hand offset and, with the
    # tilted grasps of its own that no demonstration shows, still lands the tip on the rim).
    OVER_HOLE_PHASES = frozenset({"lower", "shift", "align"})

    def __init__(
        self,
        privileged_contact: bool = True,
        seed: int = 0,
        rim_dwell: int = 0,
        grasp_miss: float = 0.0,
        grasp_offset: float = 0.0,
        dart_over_hole: bool = False,
        hole_miss: float = 0.0,
    ):
        if not isinstance(dart_over_hole, bool):
            raise ValueError(f"dart_over_hole={dart_over_hole!r} must be True or False")
        # the phases beyond FREE_SPACE_PHASES where collect's bursts act, sideways only
        self.planar_phases = self.OVER_HOLE_PHASES if dart_over_hole else frozenset()
        if not (np.isfinite(grasp_miss) and 0.0 <= grasp_miss <= MAX_GRASP_MISS):
            raise ValueError(f"grasp_miss={grasp_miss!r} must be in [0, {MAX_GRASP_MISS}] m")
        if not (np.isfinite(grasp_offset) and 0.0 <= grasp_offset <= MAX_GRASP_OFFSET):
            raise ValueError(f"grasp_offset={grasp_offset!r} must be in [0, {MAX_GRASP_OFFSET}] m")
        if not (np.isfinite(hole_miss) and 0.0 <= hole_miss <= MAX_HOLE_MISS):
            raise ValueError(f"hole_miss={hole_miss!r} must be in [0, {MAX_HOLE_MISS}] m")
        self.hole_miss = float(hole_miss)
        self.grasp_miss = float(grasp_miss)
        self.grasp_offset = float(grasp_offset)
        if (
            isinstance(rim_dwell, bool)
            or not isinstance(rim_dwell, int | np.integer)
            or rim_dwell < 0
        ):
            raise ValueError(
                f"rim_dwell={rim_dwell!r} must be a whole number of control steps >= 0"
            )
        self.privileged_contact = privileged_contact
        self.rim_dwell = int(rim_dwell)
        self.seed = seed
        self.rot6d = np.asarray(matrix_to_rot6d(DOWN), dtype=np.float64).reshape(6)

    def reset(self, env) -> None:
        self.env = env.unwrapped
        sc = self.env.scenario
        rng = np.random.default_rng([self.seed, sc.seed])
        self.hole = np.asarray(self.env.target_hole, dtype=float)
        self.hole_estimate = self.hole + np.asarray(sc.align_error)
        self.grasp_xy = np.asarray(sc.peg_xy) + rng.normal(0.0, 0.0005, 2)  # visual, ~0.5 mm
        # the descent's aim, beside the close by up to grasp_miss; the close's point, beside the
        # peg by up to grasp_offset (drawn second, so grasp_miss stores replay unchanged)
        miss = _in_disc(rng, self.grasp_miss) if self.grasp_miss > 0 else np.zeros(2)
        if self.grasp_offset > 0:
            self.grasp_xy = self.grasp_xy + _in_disc(rng, self.grasp_offset)
        self.descent_xy = self.grasp_xy + miss
        # where the carry and the lowering take the tip; drawn last, so the other options'
        # stores replay unchanged
        miss = _in_disc(rng, self.hole_miss) if self.hole_miss > 0 else np.zeros(2)
        self.carry_aim = self.hole_estimate + miss
        self.centred = self.grasp_miss == 0  # the descent's target is the grasp point
        self.target = self.env.data.mocap_pos[self.env.mocap_id].copy()
        self.width = OPEN_WIDTH
        self.phase, self.count = "approach", 0
        self.corrections = 0
        self.pressed = 0  # control steps the peg has been held pressed on the rim
        self.tip_in_hand = None  # peg tip relative to the TCP, measured once lifted
        self.slip_ref = None

    # --- helpers
    def _toward(self, goal, max_step: float) -> bool:
        delta = np.asarray(goal, float) - self.target
        dist = float(np.linalg.norm(delta))
        self.target = self.target + (delta if dist <= max_step else delta * max_step / dist)
        return dist <= max_step

    def _settled(self, tol: float = 0.003) -> bool:
        """The compliant arm has caught up with the target (it lags by cm at full speed)."""
        tcp = self.env.tcp_pose()[0]
        a = self.env.gripper_dofadr
        speed = float(np.linalg.norm(self.env.data.qvel[a : a + 3]))
        return bool(np.linalg.norm(tcp - self.target) < tol and speed < 0.003)

    def _measure_grasp(self, info) -> None:
        """Where the peg's tip sits relative to the commanded TCP (the hand-eye calibration)."""
        self.tip_in_hand = np.asarray(info["peg_tip"]) - self.target
        self.slip_ref = info["peg_tip"][2] - self.env.tcp_pose()[0][2]

    def _descend_onto(self, tip_xy, tip_z: float) -> bool:
        """One step of lowering the peg's tip onto (tip_xy, tip_z): the target straight over it,
        down by INSERT_STEP while the arm is within ALIGN_TOL of it in xy (it lags by cm after
        the carry). True once the target is there. No step waits on anything but the arm's own
        position, which the policy sees."""
        goal = self._tcp_for_tip(tip_xy, tip_z)
        self.target[:2] = goal[:2]
        tcp = self.env.tcp_pose()[0]
        over = bool(np.linalg.norm(tcp[:2] - goal[:2]) < ALIGN_TOL)
        if over:
            self.target[2] -= float(np.clip(self.target[2] - goal[2], 0.0, INSERT_STEP))
        return over and self.target[2] <= goal[2] + 1e-9

    def _action(self) -> np.ndarray:
        return np.concatenate([self.target, self.rot6d, [self.width]]).astype(np.float32)

    def _tcp_for_tip(self, tip_xy, tip_z) -> np.ndarray:
        return np.array([*tip_xy, tip_z]) - self.tip_in_hand

    def _touching(self, info) -> bool:
        """Has the peg met the box? Privileged force, or the slip a camera could see."""
        if self.privileged_contact:
            return info["peg_box_force"] > TOUCH_DETECT
        slip = (info["peg_tip"][2] - self.env.tcp_pose()[0][2]) - self.slip_ref
        return slip > VISIBLE_SLIP

    def take_over(self, env, info) -> None:
        """Go on from whatever state a policy left the episode in (`gelfusion dagger`): the peg
        not yet lifted -> re-open and grasp again (straight down if the TCP is within a few mm
        of the grasp point, else from above); lifted -> back off and shift onto the true hole,
        as after touching the rim (what the peg met is what touch tells)."""
        self.reset(env)
        tcp = self.env.tcp_pose()[0]
        self.target = tcp.copy()
        if not info["progress"]["lifted"]:
            # the peg where it stands now: the policy may have pushed it
            tip, axis = np.asarray(info["peg_tip"]), np.asarray(info["peg_axis"])
            noise = self.grasp_xy - np.asarray(self.env.scenario.peg_xy)
            self.grasp_xy = (tip + axis * (2 * PEG_HALF_LENGTH - GRASP_BELOW_TOP))[:2] + noise
            self.descent_xy, self.centred = self.grasp_xy.copy(), True
            off = float(np.linalg.norm(tcp[:2] - self.grasp_xy))
            self.phase = "descend" if off < TAKEOVER_SLIDE else "approach"
            return
        self.width = CLOSE_WIDTH
        self._measure_grasp(info)
        self.hole_estimate = self.hole.copy()
        self.phase, self.corrections = "back_off", 1

    # --- the script
    def act(self, obs, info) -> np.ndarray:
        self.count += 1
        p = self.phase
        top = 2 * PEG_HALF_LENGTH
        if p == "approach":
            if self._toward([*self.descent_xy, top + 0.05], FAST):
                self.phase = "descend"
        elif p in ("descend", "settle"):
            goal_xy = self.grasp_xy if self.centred else self.descent_xy
            if self._toward([*goal_xy, top - GRASP_BELOW_TOP], SLOW):
                self.phase = "settle"  # the target at the grasp height: wait for the arm
                if self._settled():
                    # beside the peg (grasp_miss): slide onto it first
                    self.phase, self.count = ("close", 0) if self.centred else ("centre", 0)
        elif p == "centre":
            if self._toward([*self.grasp_xy, top - GRASP_BELOW_TOP], CENTRE_STEP):
                self.centred, self.phase = True, "settle"
        elif p == "close":
            self.width = CLOSE_WIDTH
            if self.count >= CLOSE_STEPS:
                self.phase = "lift"
        elif p == "lift":
            carry_z = BOX_TOP + HOVER + top - GRASP_BELOW_TOP
            if self._toward([*self.target[:2], carry_z], SLOW) and self._settled():
                self._measure_grasp(info)
                self.phase = "transport"
        elif p == "transport":
            if self._toward(self._tcp_for_tip(self.carry_aim, BOX_TOP + HOVER), FAST):
                self.phase = "lower"
        elif p == "lower":
            if self._toward(self._tcp_for_tip(self.carry_aim, BOX_TOP + 0.012), SLOW):
                self.phase = "shift" if self.hole_miss > 0 else "align"
        elif p == "shift":
            if self._toward(self._tcp_for_tip(self.hole_estimate, BOX_TOP + 0.012), CENTRE_STEP):
                self.phase = "align"
        elif p == "align":
            # the peg's tip over the estimate (the hand-eye offset measured once lifted), lowered
            # as soon as the arm is over it: no hover that ends on a cue no image shows (a 0.5 mm
            # tip error and a settled arm, which every policy waited on above the hole)
            if self._descend_onto(self.hole_estimate, BOX_TOP + 0.004):
                self.phase = "insert"
        elif p == "insert":
            if info["peg_tip"][2] < BOX_TOP - INSERT_DEPTH - 0.004:
                self.phase, self.count = "release", 0
            elif self._touching(info) and info["peg_tip"][2] > BOX_TOP - 0.004:
                # fine alignment: the peg is on the rim, not in the hole; correct the estimate
                self.pressed += 1
                if self.pressed > self.rim_dwell:
                    self.phase, self.corrections = "back_off", self.corrections + 1
                    self.hole_estimate = self.hole.copy()
                    self.pressed = 0
                else:  # until touch registers, a light press: the target just below the TCP
                    self.target[2] = self.env.tcp_pose()[0][2] - RIM_PRESS
            else:  # slowly until the tip is past the rim, then faster down the hole
                past_rim = info["peg_tip"][2] < BOX_TOP - 0.004
                self.target = self.target - np.array([0.0, 0.0, 0.004 if past_rim else INSERT_STEP])
        elif p == "back_off":
            lift = BOX_TOP + 0.003 - info["peg_tip"][2]
            self.target = self.target + np.array(
                [0.0, 0.0, float(np.clip(lift, 0.0, 0.002)) + 0.001]
            )
            if lift < 0:
                self._measure_grasp(info)  # the push may have slid the peg in the pads
                self.phase = "align"
        elif p == "release":
            self.width = OPEN_WIDTH
            if self.count >= RELEASE_STEPS:
                self.phase = "retreat"
        elif p == "retreat":
            self._toward([*self.target[:2], top + 0.08], SLOW)
        return self._action()
