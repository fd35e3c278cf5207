"""The simulated rig end to end: MuJoCo world + sensors + SafeRobot + runner, for a few seconds."""

from __future__ import annotations

import mujoco  # noqa: F401  (a core dependency: never skipped)
import numpy as np

from gelfusion import schema
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.hardware.rig import Rig, load_rig
from gelfusion.hardware.runner import Runner
from gelfusion.hardware.safety import SafeRobot
from gelfusion.hardware.sync import PoseBuffer, Synchronizer


class SlideRight:
    """Scripted stand-in policy: from the observed pose, 1 cm per action step along +x."""

    def predict_action(self, obs):
        pos = obs[schema.EEF_POS][0, -1].numpy().astype(np.float64)
        rot = axis_angle_to_rot6d(obs[schema.EEF_ROT][0, -1].numpy().astype(np.float64))
        width = float(obs[schema.GRIPPER][0, -1, 0])
        steps = np.arange(16)[:, None]
        return np.concatenate(
            [pos + steps * [0.01, 0, 0], np.broadcast_to(rot, (16, 6)), np.full((16, 1), width)], 1
        )[None]


def test_sim_rig_runs_the_hardware_loop_and_moves_the_gripper():
    rig_config = load_rig("sim")
    with Rig(rig_config).open() as rig:
        safe = SafeRobot(rig.robot, rig_config.safety_limits())
        start = safe.get_state().pos.copy()
        sync = Synchronizer(rig.buffers, PoseBuffer(), rig_config.sync_config())
        cfg = rig_config.runner_config()
        cfg.image_sizes = {
            schema.CAMERA: (96, 96),
            schema.GEL_LEFT: (64, 64),
            schema.GEL_RIGHT: (64, 64),
        }
        summary = Runner(SlideRight(), safe, sync, cfg).run(2.5)
        end = safe.get_state().pos
        world_rate = rig.world.step_rate()
    assert summary["stop_reason"] == "", summary
    assert summary["chunks"] >= 3 and summary["commands_sent"] > 40
    assert end[0] - start[0] > 0.05  # it slid right (0.1 m/s commanded, soft-weld lag)
    assert abs(end[1] - start[1]) < 0.01
    assert world_rate > 8.0  # 20 Hz target; loose for a contended CPU
