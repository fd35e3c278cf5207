"""Surface wiping (paper Sec. 4.1, Appendix C.1): one left-to-right pass erasing ink on a whiteboard.

The eraser is held from reset. The board's height (and a slight slope along the pass) varies per
episode and the board is uniform white, so the wrist camera cannot tell how far down it is: the
policy must find contact (Stage 1) and keep the pressing force in a working band over the whole
pass (Stage 2). The eraser hangs in the grasp on a spring (the gel's shear plus the grip's give):
pressing pushes it up between the pads, so the GelSight images show the handle's edge moving
towards the palm and the tapered handle pressing deeper (more contact area); past `SLIP_LIMIT`
the edge leaves the pads' view, the paper's overpressure. Ink points under a pressing felt
sub-pad are erased only while the total force is in [ERASE_FORCE, DAMAGE_FORCE]; more than 10 cm
of ink left is `floating`.

Parts: `scene` (board, ink pool, eraser), `scenarios` (Table 1, the test set, the ink),
`judge` (outcome), `expert` (scripted pass), `env` (`WipeEnv`).
"""

from __future__ import annotations

from gelfusion.sim.tasks.wipe.env import MAX_STEPS, WipeEnv
from gelfusion.sim.tasks.wipe.expert import Expert
from gelfusion.sim.tasks.wipe.judge import FAILURE_MODES, PHASES
from gelfusion.sim.tasks.wipe.scenarios import Scenario, test_scenarios, train_scenarios

__all__ = [
    "FAILURE_MODES",
    "MAX_STEPS",
    "PHASES",
    "Expert",
    "Scenario",
    "WipeEnv",
    "test_scenarios",
    "train_scenarios",
]
