"""`benchmarks/hole_occlusion.py`: rays from the wrist camera to the hole's opening find the
carried peg in front of it once the expert holds the peg over it, and see past where the peg was
once it is moved away; another camera mount is the one `gripper.xml` writes as xyaxes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco
import numpy as np

from gelfusion.sim import make_env
from gelfusion.sim.tasks import insertion

_PATH = Path(__file__).parents[1] / "benchmarks" / "hole_occlusion.py"
_spec = importlib.util.spec_from_file_location("hole_occlusion", _PATH)
occlusion = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(occlusion)


def test_the_carried_peg_hides_the_opening_it_is_held_over():
    env = make_env("insertion")
    raw = env.unwrapped
    try:
        quat = raw.model.cam_quat[raw.wrist_cam].copy()
        occlusion.mount_camera(raw, raw.model.cam_pos[raw.wrist_cam].copy(), 20.0)
        np.testing.assert_allclose(raw.model.cam_quat[raw.wrist_cam], quat, atol=1e-4)
        sc = insertion.train_scenarios(1, seed=0)[0]
        obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
        expert = insertion.Expert(seed=0)
        expert.reset(raw)
        points = occlusion.opening_points(np.asarray(info["target_hole"]))
        assert len(points) == 1 + 3 * occlusion.ANGLES
        np.testing.assert_allclose(points[0, :2], info["target_hole"])
        while expert.phase != "align":
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            assert not (terminated or truncated)
        held, blockers = occlusion.seen_by_camera(raw, points)
        assert held.mean() < 0.6 and set(blockers) == {"peg"}  # the peg stands in front of it
        assert len(blockers) == (~held).sum()
        # the same camera with the peg lifted out of the way, 1 m up: the opening in plain view
        adr = raw.model.jnt_qposadr[raw.model.body("peg").jntadr[0]]
        raw.data.qpos[adr + 2] += 1.0
        mujoco.mj_forward(raw.model, raw.data)
        free, blockers = occlusion.seen_by_camera(raw, points)
    finally:
        env.close()
    assert free.mean() > 0.9 and "peg" not in blockers
