"""Peg insertion (paper Sec. 4.2, Appendix C.2): grasp a peg, carry it to a puzzle box, insert it.

The box has a round target hole (1.5 mm radial clearance) and square and triangular distractor
holes the peg also fits into; its pose follows the paper's Table 2. The peg (20 mm, 8 cm long)
is held lightly by its upper end, which lies inside the pads' view. In the final phase the
gripper and the peg hide the hole from the wrist camera, so the last millimetres of misalignment
show up only as contact (see `env`). Outcomes and phases: `judge`.

Parts: `scene` (box and peg), `scenarios` (Table 2, the test set), `judge`, `expert` (visual
coarse alignment, contact-triggered fine alignment), `env` (`InsertionEnv`).
"""

from __future__ import annotations

from gelfusion.sim.tasks.insertion.env import MAX_STEPS, InsertionEnv
from gelfusion.sim.tasks.insertion.expert import Expert
from gelfusion.sim.tasks.insertion.judge import FAILURE_MODES, PHASES
from gelfusion.sim.tasks.insertion.scenarios import Scenario, test_scenarios, train_scenarios

__all__ = [
    "FAILURE_MODES",
    "MAX_STEPS",
    "PHASES",
    "Expert",
    "InsertionEnv",
    "Scenario",
    "test_scenarios",
    "train_scenarios",
]
