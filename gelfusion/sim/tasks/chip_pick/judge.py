"""Success and failure of a chip pick, as a pure function of the state after each control step.

Success, as the paper measures it: the force proxy at maximal deformation is within 20 % of the
demonstrations' mean (DEMO_FORCE_PROXY), the chip is intact and lands on the plate. Failure
modes: `broken` (too forceful: the chip cracked, or the proxy is over the band), `too_gentle`
(proxy under the band, or the chip slipped out of the closed fingers) and `missed_plate` (a
grasp in the band, but the chip ends elsewhere or is still held at MAX_STEPS). The episode is
decided once the chip breaks, or rests out of hand for 3 steps, or time is up.
Phases: reach, grasp (both pads on the chip), lift, place (the chip ends on the plate).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from gelfusion.sim.contract import Outcome, get_task
from gelfusion.sim.tasks.chip_pick.scene import PLATE_RADIUS, PLATE_TOP, PLATE_XY, STAND_TOP

SPEC = get_task("chip_pick")
FAILURE_MODES = SPEC.failure_modes
PHASES = SPEC.phases
BREAK_FORCE = 1.9  # N on either pad: the chip cracks (near the band's top, see TARGET_FORCE)
# N: the demonstrations squeeze with 87 % of the breaking force; at 64 px the +-20 % proxy band
# spans about 1.43-1.85 N (the proxy grows faster than linearly with force).
TARGET_FORCE = 1.65
BAND = 0.20  # success: force proxy within +-20 % of the demonstrations' mean (the paper's rule)
# Mean force proxy (binarized residual mean, averaged over the two pads) at maximal deformation
# over the privileged expert's demonstrations on train_scenarios(50, seed=0), per GelSight image
# width (the fraction of pixels over the threshold depends on the resolution); measured with
# `python -m gelfusion.sim.tasks.chip_pick.calibrate --calibrate --size small|paper` on the sensor
# model of 2026-12-13 (tactile threshold 20/255): 50/50 delivered, std 0.0005 / 0.0004 (cv < 1 %).
DEMO_FORCE_PROXY = {64: 0.0608, 224: 0.0474}
REST_Z = STAND_TOP + 0.0008  # m, the chip's height on its holder
IN_HAND_FORCE = 0.02  # N on both pads: the chip is in the hand


@dataclass(frozen=True)
class ChipState:
    """What the judge reads after one control step (privileged simulator state)."""

    forces: tuple[float, float]  # N of the chip on the left and right pads
    proxy: float  # the GelSight force proxy (mean binarized residual of both pads)
    chip_pos: np.ndarray  # (3,) world position of the chip's first half
    chip_speed: float  # m/s
    width_cmd: float  # m, the gripper's width command
    broken: bool  # the chip has cracked
    last_step: bool = False  # the episode's step limit is reached


@dataclass(frozen=True, eq=False)
class ChipProgress:
    """The episode so far: the chip's length, the demonstrations' proxy, and what happened."""

    length: float  # m, the scenario's chip
    demo_proxy: float
    broken: bool = False
    lifted: bool = False
    slipped: bool = False
    out_of_hand: bool = False
    peak_proxy: float = 0.0  # at the moment of maximal deformation
    peak_force: float = 0.0
    rest_steps: int = 0
    outcome: Outcome = Outcome(phase=PHASES[0])

    def relative_force(self) -> float:
        return self.peak_proxy / self.demo_proxy if self.demo_proxy > 0 else float("nan")


def _finish(p: ChipProgress, chip_pos: np.ndarray, phase: str) -> ChipProgress:
    rel = p.relative_force()
    on_plate = bool(
        np.linalg.norm(chip_pos[:2] - PLATE_XY) < PLATE_RADIUS - 0.004
        and chip_pos[2] < PLATE_TOP + 0.02
    )
    mode = None
    if p.broken or rel > 1 + BAND:
        mode = "broken"
    elif rel < 1 - BAND or p.slipped:
        mode = "too_gentle"
    elif not on_plate:
        mode = "missed_plate"
    if on_plate:
        phase = PHASES[-1]
    return replace(p, outcome=Outcome(True, mode is None, mode, phase))


def judge(p: ChipProgress, s: ChipState) -> ChipProgress:
    """The progress after one control step; unchanged once done."""
    if p.outcome.done:
        return p
    in_hand = min(s.forces) > IN_HAND_FORCE
    lifted = p.lifted or bool(in_hand and s.chip_pos[2] > REST_Z + 0.01)
    out_of_hand, slipped = p.out_of_hand, p.slipped
    if lifted and not in_hand and not out_of_hand:
        # lost while the fingers were still commanded closed on it: a slip, not a release
        out_of_hand, slipped = True, s.width_cmd < p.length - 0.001
    fell = s.chip_pos[2] < STAND_TOP - 0.005
    resting = s.chip_speed < 0.02
    rests = resting and not in_hand and (lifted or fell)
    phase = p.outcome.phase
    for reached, name in ((in_hand, "grasp"), (lifted, "lift")):
        if reached and PHASES.index(name) > PHASES.index(phase):
            phase = name
    p = replace(
        p,
        broken=p.broken or s.broken or max(s.forces) > BREAK_FORCE,
        lifted=lifted,
        slipped=slipped,
        out_of_hand=out_of_hand,
        peak_proxy=max(p.peak_proxy, s.proxy),
        peak_force=max(p.peak_force, max(s.forces)),
        rest_steps=p.rest_steps + 1 if rests else 0,
        outcome=Outcome(phase=phase),
    )
    if p.broken or p.rest_steps >= 3 or s.last_step:
        return _finish(p, s.chip_pos, phase)
    return p
