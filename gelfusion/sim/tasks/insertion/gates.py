"""When a supervisor takes the peg insertion over from a policy (`gelfusion dagger`).

Each gate watches the episode before every policy action and fires where the learned policies
are measured to go wrong (`results/insertion/investigation.md`): closing the gripper off the peg
or above the grasp height, pushing the standing peg with the open gripper (the two end most of
their trials, at the grasp), and pressing the peg on the box short of the hole (they stall on
the rim instead of backing off). The expert's `take_over` then
finishes the episode from that state, so the recovery is recorded from where the policy went.
`OverHole` (opt-in) takes over just before the carried peg meets the box at the hole, so the
placement of the tip is shown from the policy's own grasps. `Hover` (opt-in) takes over a carried
peg that stalls near the hole without coming down, as the image heads' time-outs do, so the last
centimetres onto the hole are shown from where the policy stops.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from gelfusion.sim.tasks.insertion.env import GRIPPER_BODIES
from gelfusion.sim.tasks.insertion.expert import (
    CLOSE_WIDTH,
    GRASP_BELOW_TOP,
    OPEN_WIDTH,
    TOUCH_DETECT,
)
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, PEG_HALF_LENGTH

GRASP_XY_TOL = 0.005  # m: a close commanded further than this from the peg's axis ...
GRASP_Z_TOL = 0.005  # m: ... or this far above the expert's grasp height is taken over
RIM_ZONE = 0.004  # m: the peg's tip above BOX_TOP - RIM_ZONE is on the box, not down the hole
CLOSING = (OPEN_WIDTH + CLOSE_WIDTH) / 2  # a commanded width below this closes the gripper
KNOCK_FORCE = 0.2  # N the open gripper may push on the standing peg (its weight is 0.3 N)
HOLE_XY = 0.015  # m: the carried tip this close to the hole's centre (xy) ...
HOLE_Z = 0.010  # m: ... and this low over the box top is about to go in or meet the rim
HOVER_XY = 0.03  # m: a carried tip this close to the hole's centre (xy) ...
HOVER_DROP = 0.002  # m: ... that comes down less than this over the gate's steps stalls there


def _tip_off_hole(info: dict) -> tuple[np.ndarray, float]:
    """The peg's tip (3,) and its xy distance to the target hole's centre (m)."""
    tip = np.asarray(info["peg_tip"])
    return tip, float(np.linalg.norm(tip[:2] - np.asarray(info["target_hole"])))


class OffPegClose:
    """The policy starts to close the gripper (a close commanded after an open one) before the
    peg is lifted, with the TCP more than `GRASP_XY_TOL` from the peg's axis or `GRASP_Z_TOL`
    above the expert's grasp height."""

    name = "grasp"

    def __init__(self):
        self.was_open = True

    def reset(self) -> None:
        self.was_open = True

    def __call__(self, env, info: dict, action: np.ndarray) -> bool:
        closing = bool(action[9] < CLOSING)
        starts, self.was_open = closing and self.was_open, not closing
        if not starts or info["progress"]["lifted"]:
            return False
        tcp = env.tcp_pose()[0]
        off = float(np.linalg.norm(tcp[:2] - np.asarray(info["peg_tip"])[:2]))
        high = tcp[2] - (2 * PEG_HALF_LENGTH - GRASP_BELOW_TOP)
        return off > GRASP_XY_TOL or high > GRASP_Z_TOL


class OpenPush:
    """The gripper, commanded open, pushes on the peg before it is lifted (more than
    `KNOCK_FORCE`): a finger descending onto it or sweeping into it, which tips it over."""

    name = "knock"

    def reset(self) -> None:
        pass

    def __call__(self, env, info: dict, action: np.ndarray) -> bool:
        if info["progress"]["lifted"] or action[9] < CLOSING:
            return False
        return sum(env.contact_force(b, "peg") for b in GRIPPER_BODIES) > KNOCK_FORCE


class RimPress:
    """The lifted peg has pressed on the box (its tip above the hole's rim, peg-box force above
    the expert's contact threshold) for `steps` control steps in a row."""

    name = "rim"

    def __init__(self, steps: int = 2):
        if steps < 1:
            raise ValueError(f"steps={steps!r} must be >= 1")
        self.steps = steps
        self.count = 0

    def reset(self) -> None:
        self.count = 0

    def __call__(self, env, info: dict, action: np.ndarray) -> bool:
        on_box = np.asarray(info["peg_tip"])[2] > BOX_TOP - RIM_ZONE
        pressing = info["progress"]["lifted"] and on_box and info["peg_box_force"] > TOUCH_DETECT
        self.count = self.count + 1 if pressing else 0
        return self.count >= self.steps


class OverHole:
    """The lifted peg's tip comes down to within `HOLE_Z` of the box top, within `HOLE_XY` of the
    hole's centre, before it presses on the box: the expert then puts the tip over the hole
    from the peg's place in the policy's own grasp (tilted, off-centre: offsets no demonstration's
    clean grasp shows) and inserts it. Not among the default gates: it takes over trials that
    would have gone in as well."""

    name = "hole"
    default = False  # `gelfusion dagger` without --gates leaves it out

    def reset(self) -> None:
        pass

    def __call__(self, env, info: dict, action: np.ndarray) -> bool:
        tip, off = _tip_off_hole(info)
        near = off < HOLE_XY
        low = tip[2] < BOX_TOP + HOLE_Z
        return bool(
            info["progress"]["lifted"] and near and low and info["peg_box_force"] < TOUCH_DETECT
        )


class Hover:
    """The lifted peg's tip stays within `HOVER_XY` of the hole's centre (xy), above the rim zone
    (`HOLE_Z` over the box top), for `steps` control steps in a row and comes down less than
    `HOVER_DROP` over them: the policy stalls beside or over the hole. The expert backs off and
    puts the tip onto the true hole from there. Not among the default gates."""

    name = "hover"
    default = False

    def __init__(self, steps: int = 20):
        if steps < 2:
            raise ValueError(f"steps={steps!r} must be >= 2")
        self.steps = steps
        self.heights: deque[float] = deque(maxlen=steps)

    def reset(self) -> None:
        self.heights.clear()

    def __call__(self, env, info: dict, action: np.ndarray) -> bool:
        tip, off = _tip_off_hole(info)
        near = off < HOVER_XY
        if not (info["progress"]["lifted"] and near and tip[2] > BOX_TOP + HOLE_Z):
            self.heights.clear()
            return False
        self.heights.append(float(tip[2]))
        full = len(self.heights) == self.steps
        return full and self.heights[0] - self.heights[-1] < HOVER_DROP


GATES = {gate.name: gate for gate in (OffPegClose, OpenPush, RimPress, OverHole, Hover)}
