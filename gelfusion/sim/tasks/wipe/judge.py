"""Success and failure of a wiping pass, as a pure function of the state after each control step.

Ink is erased only while the felt presses the board with a total force in [ERASE_FORCE,
DAMAGE_FORCE] (the env does that). The judge: pressing harder than DAMAGE_FORCE, pushing the
handle's edge past SLIP_LIMIT towards the palm or losing the handle is `overpressure` (the
paper's sensor damage); once the pass is over (the eraser past the ink, or time is up), more
than RESIDUAL_LIMIT of ink left is `floating`. Phases: approach, contact (the felt on the board),
wipe (ink erased), wiped (the pass succeeded).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from gelfusion.sim.contract import Outcome, get_task
from gelfusion.sim.tasks.wipe.scene import HANDLE_HALF_WIDTH

SPEC = get_task("wipe")
FAILURE_MODES = SPEC.failure_modes
PHASES = SPEC.phases
ERASE_FORCE = 4.0  # N: below this total pressing force the felt glides over the ink
DAMAGE_FORCE = 12.0  # N: above this the gel is damaged ...
SLIP_LIMIT = 0.0045  # m: ... or the handle's edge is pushed to the rim of the pads' view
RESIDUAL_LIMIT = 0.10  # m of un-erased ink line: more is `floating`
PASS_MARGIN = 0.03  # m: the pass is over once the eraser centre is this far right of the ink
CONTACT_FORCE = 0.5  # N of felt on board: the contact phase is reached


@dataclass(frozen=True)
class WipeState:
    """What the judge reads after one control step (privileged simulator state)."""

    board_force: float  # N, total normal force of the board on the felt
    eraser_slide: float  # m the eraser is pushed up into the grasp
    gripper_width: float  # m between the gel surfaces
    eraser_x: float  # m, the felt centre along the pass (board frame)
    ink_end_x: float  # m, right end of the ink (board frame)
    ink_remaining: float  # m of ink line not erased
    erased: float  # fraction of the ink erased
    last_step: bool  # the episode's step limit is reached


@dataclass(frozen=True)
class WipeProgress:
    """The episode so far: only the outcome (the erased ink lives in the env)."""

    outcome: Outcome = Outcome(phase=PHASES[0])


def _reached(progress: WipeProgress, phase: str) -> str:
    return PHASES[max(PHASES.index(progress.outcome.phase), PHASES.index(phase))]


def judge(progress: WipeProgress, s: WipeState) -> WipeProgress:
    """The progress after one control step; unchanged once done."""
    if progress.outcome.done:
        return progress
    phase = progress.outcome.phase
    if s.board_force > CONTACT_FORCE:
        phase = _reached(progress, "contact")
    if s.erased > 0:
        phase = _reached(progress, "wipe")
    held = s.gripper_width < 2 * HANDLE_HALF_WIDTH  # the pads are still on the handle
    if s.board_force > DAMAGE_FORCE or s.eraser_slide > SLIP_LIMIT or not held:
        return replace(progress, outcome=Outcome(True, False, "overpressure", phase))
    if s.eraser_x > s.ink_end_x + PASS_MARGIN or s.last_step:
        if s.ink_remaining <= RESIDUAL_LIMIT:
            return replace(progress, outcome=Outcome(True, True, None, PHASES[-1]))
        return replace(progress, outcome=Outcome(True, False, "floating", phase))
    return replace(progress, outcome=Outcome(phase=phase))
