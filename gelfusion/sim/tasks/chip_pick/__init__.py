"""Fragile chip picking (paper Sec. 4.3, Appendix C.3): grasp a saddle-shaped chip by its ends,
carry it over a plate and drop it in, without breaking it.

Chips vary in size and stiffness between episodes, so no fixed gripper width gives the target
grip force: the size is visible to the wrist camera, the stiffness is not; the grip force shows
in the GelSight images. Success, as the paper measures it: the force proxy at maximal
deformation is within 20 % of the demonstrations' mean, the chip is intact and lands on the
plate (`judge`).

Parts: `scene` (chip, holder, plate), `scenarios` (the chip population, the test set), `judge`,
`expert` (force-targeted closing), `calibrate` (measures the demonstrations' force proxy),
`env` (`ChipPickEnv`).
"""

from __future__ import annotations

from gelfusion.sim.tasks.chip_pick.env import MAX_STEPS, ChipPickEnv
from gelfusion.sim.tasks.chip_pick.expert import Expert
from gelfusion.sim.tasks.chip_pick.judge import FAILURE_MODES, PHASES
from gelfusion.sim.tasks.chip_pick.scenarios import Scenario, test_scenarios, train_scenarios

__all__ = [
    "FAILURE_MODES",
    "MAX_STEPS",
    "PHASES",
    "ChipPickEnv",
    "Expert",
    "Scenario",
    "test_scenarios",
    "train_scenarios",
]
