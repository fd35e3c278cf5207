"""The peg-insertion env: box and peg placed per scenario, the peg's state judged every step.

The peg (20 mm, 8 cm long) is held lightly by its upper end, which lies inside the pads' view. In
the final phase the gripper and the peg hide the hole from the wrist camera, so the last
millimetres of misalignment show up only as contact: a peg landing on the rim is pushed up and
slides in the gel (its end moves in the GelSight image) while the camera sees nothing change
until the slip is centimetre-sized.
"""

from __future__ import annotations

import mujoco
import numpy as np

from gelfusion.sim.env import GelSightGripperEnv
from gelfusion.sim.tasks.insertion import judge as insertion_judge
from gelfusion.sim.tasks.insertion import scene
from gelfusion.sim.tasks.insertion.judge import FORCE_LIMIT, InsertionProgress, PegState
from gelfusion.sim.tasks.insertion.scenarios import Scenario, sample_scenario
from gelfusion.sim.tasks.insertion.scene import PEG_HALF_LENGTH

MAX_STEPS = 150


GRIPPER_BODIES = ("gripper", "left_finger", "right_finger")
HOLD_FORCE = 0.2  # N on each pad from the peg counts as held


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class InsertionEnv(GelSightGripperEnv):
    """Peg insertion on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "insertion"
    default_max_steps = MAX_STEPS
    # Wider than the other tasks' 90 degrees, toward the paper's 150-degree wide-angle lens (a
    # 96 px pinhole at 120 degrees vertical spans 135 degrees on its diagonal). At 90 degrees the
    # target hole is in the image in 41 of 130 lift steps and 74 of 95 transport steps of ten
    # expert episodes; at 120, in 119 / 130 and 95 / 95 (the box shows while the peg is carried).
    wrist_fovy_deg = 120.0
    scenario_type = Scenario
    judge = staticmethod(insertion_judge.judge)

    # --- hooks
    def build_scene(self, spec: mujoco.MjSpec) -> None:
        scene.build(spec)

    def sample_scenario(self, rng: np.random.Generator) -> Scenario:
        return sample_scenario(int(rng.integers(2**31)))

    def randomize(self, rng: np.random.Generator) -> None:
        sc, box = self.scenario, self.model.body("puzzle_box").mocapid[0]
        self.data.mocap_pos[box] = (*sc.box_xy, 0.0)
        self.data.mocap_quat[box] = _yaw_quat(sc.box_yaw)
        self.set_free_body_pose("peg", (*sc.peg_xy, PEG_HALF_LENGTH + 1e-4))

    def initial_progress(self) -> InsertionProgress:
        return InsertionProgress.start(self.scenario)

    def judge_state(self) -> PegState:
        return self.peg_state()

    @property
    def target_hole(self) -> np.ndarray:
        """World xy of the round hole's centre (privileged)."""
        return self.progress.target

    def task_info(self) -> dict:
        s = self.peg_state()
        return {
            "scenario": self.scenario,
            "peg_tip": s.peg_tip,
            "peg_axis": s.peg_axis,
            "peg_box_force": s.peg_box_force,
            "gripper_box_force": s.gripper_box_force,
            "held": s.held,
            "target_hole": self.target_hole.copy(),
            "progress": self.progress.report(s),
        }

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
            last_step=self.last_step,
        )
