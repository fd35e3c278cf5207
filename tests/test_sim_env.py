"""Behaviour of the simulated GelSight gripper env (gelfusion.sim.env): API, coupling, grasp, errors."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gelfusion import schema
from gelfusion.errors import SimError
from gelfusion.geometry import axis_angle_to_matrix, matrix_to_rot6d
from gelfusion.sim import GelSightGripperEnv, Grasp, SimConfig
from gelfusion.sim.env import DOWN

DOWN6 = matrix_to_rot6d(DOWN)


BOX = mujoco.mjtGeom.mjGEOM_BOX


class PressBoard(GelSightGripperEnv):
    """A held block above a board whose height is random per episode."""

    def build_scene(self, spec):
        board = spec.worldbody.add_body(name="board", pos=[0, 0, 0.05])
        board.add_geom(name="board", type=BOX, size=[0.15, 0.15, 0.01], rgba=[0.95, 0.95, 0.95, 1])
        block = spec.worldbody.add_body(name="block", pos=[0, 0.3, 0.02])
        block.add_freejoint()
        block.add_geom(name="block", type=BOX, size=[0.025, 0.015, 0.02], mass=0.05)

    def randomize(self, rng):
        self.board_top = float(rng.uniform(0.03, 0.08))
        self.model.body_pos[self.body_id("board")] = (0, 0, self.board_top - 0.01)

    def initial_pose(self, rng):
        return np.array([0.0, 0.0, 0.2]), DOWN

    def initial_grasp(self, rng):
        return Grasp(body="block", pos=(0.0, 0.0, 0.01), width=0.024)

    def task_info(self):
        return {"board_force": self.contact_force("block", "board")}


class Table(GelSightGripperEnv):
    """Empty gripper above a fixed table top at z = 0.12."""

    def build_scene(self, spec):
        table = spec.worldbody.add_body(name="table", pos=[0, 0, 0.1])
        table.add_geom(name="table", type=BOX, size=[0.2, 0.2, 0.02])

    def initial_pose(self, rng):
        return np.array([0.0, 0.0, 0.2]), DOWN


@pytest.fixture(scope="module")
def board_env():
    env = PressBoard(SimConfig.for_size("small"))
    yield env
    env.close()


def test_observation_follows_the_raw_observation_contract(board_env):
    obs, info = board_env.reset(seed=0)
    expected = {
        schema.CAMERA: ((96, 96, 3), np.uint8),
        schema.GEL_LEFT: ((64, 64, 3), np.uint8),
        schema.GEL_RIGHT: ((64, 64, 3), np.uint8),
        schema.EEF_POS: ((3,), np.float32),
        schema.EEF_ROT: ((3,), np.float32),
        schema.GRIPPER: ((1,), np.float32),
    }
    assert {k: (v.shape, v.dtype) for k, v in obs.items()} == expected
    assert board_env.observation_space.contains(obs)
    assert {"gel_left_force", "gel_right_force", "gel_left_penetration", "board_force"} <= set(info)


def test_reset_with_the_same_seed_reproduces_the_first_observation(board_env):
    a, _ = board_env.reset(seed=3)
    top_a = board_env.board_top
    board_env.reset(seed=4)
    b, _ = board_env.reset(seed=3)
    assert board_env.board_top == top_a
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_initial_grasp_holds_the_object_between_both_pads(board_env):
    _, info = board_env.reset(seed=0)
    assert info["gel_left_force"] > 2.0 and info["gel_right_force"] > 2.0
    block, _ = board_env.body_pose("block")
    tcp, _ = board_env.tcp_pose()
    for _ in range(10):  # lift 5 cm: the block comes along
        obs, *_ = board_env.step(np.r_[tcp + [0, 0, 0.05], DOWN6, 0.024])
    lifted, _ = board_env.body_pose("block")
    assert lifted[2] - block[2] == pytest.approx(0.05, abs=0.003)


def test_contact_force_grows_with_commanded_depth():
    env = Table(SimConfig(render=False))
    env.reset(seed=0)
    forces = []
    # fingertips reach 14 mm past the TCP: first contact with the table top (z = 0.12) at TCP z = 0.134
    for depth in (0.002, 0.005, 0.01, 0.015):
        for _ in range(15):
            env.step(np.r_[0.0, 0.0, 0.134 - depth, DOWN6, 0.06])
        forces.append(
            sum(env.contact_force(b, "table") for b in ("gripper", "left_finger", "right_finger"))
        )
    assert all(b > 1.2 * a for a, b in zip(forces, forces[1:])), forces
    assert 5.0 < forces[2] < 60.0  # ~2 kN/m: an impedance-controlled arm, not a rigid one


def test_tcp_tracks_a_commanded_pose_in_free_space():
    env = Table(SimConfig(render=False))
    env.reset(seed=0)
    R = np.asarray(axis_angle_to_matrix(np.array([0.0, 0.0, 0.4]))) @ DOWN
    target = np.array([0.03, -0.02, 0.25])
    for _ in range(20):
        obs, *_ = env.step(np.r_[target, matrix_to_rot6d(R), 0.05])
    pos, R_now = env.tcp_pose()
    assert np.linalg.norm(pos - target) < 1e-3
    assert np.degrees(np.arccos(np.clip((np.trace(R_now.T @ R) - 1) / 2, -1, 1))) < 1.0
    assert obs[schema.GRIPPER][0] == pytest.approx(0.05, abs=5e-4)


def test_gripper_squeeze_force_is_limited_by_the_actuator():
    env = PressBoard(SimConfig(render=False, gripper_force_limit=5.0))
    _, info = env.reset(seed=0)
    for _ in range(5):
        _, _, _, _, info = env.step(np.r_[env.tcp_pose()[0], DOWN6, 0.0])  # close hard on the block
    assert 3.0 < info["gel_left_force"] < 5.5


def test_invalid_action_raises_sim_error(board_env):
    board_env.reset(seed=0)
    with pytest.raises(SimError, match="10 finite numbers"):
        board_env.step(np.zeros(7))
    with pytest.raises(SimError, match="10 finite numbers"):
        board_env.step(np.r_[np.nan, np.zeros(9)])


def test_a_scene_that_does_not_compile_raises_sim_error():
    class Bad(GelSightGripperEnv):
        def build_scene(self, spec):
            spec.worldbody.add_geom(type=BOX, size=[0.1, 0.1, 0.1], material="no_such_material")

    with pytest.raises(SimError, match="Bad: the scene does not compile"):
        Bad(SimConfig(render=False))


def test_a_bare_gripper_episode_only_ends_by_truncation():
    env = Table(SimConfig(render=False, max_episode_steps=2))
    _, info = env.reset(seed=0)
    assert info["done"] is False and "success" not in info
    hold = np.r_[0.0, 0.0, 0.2, DOWN6, 0.05]
    _, reward, terminated, truncated, info = env.step(hold)
    assert (terminated, truncated, reward) == (False, False, 0.0)
    assert env.step(hold)[2:4] == (False, True)


def test_control_rate_must_divide_into_physics_steps():
    with pytest.raises(SimError, match="whole number of physics steps"):
        SimConfig(control_hz=7.0, physics_dt=0.002)


def test_unsupported_gl_backend_is_reported(monkeypatch):
    from gelfusion.sim.render import open_gl_context

    monkeypatch.setenv("MUJOCO_GL", "vulkan")
    with pytest.raises(SimError, match="MUJOCO_GL='vulkan'"):
        open_gl_context(8, 8)


def test_gymnasium_env_checker_passes(board_env):
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")  # absolute poses
        check_env(board_env, skip_render_check=True)


def test_size_and_step_limit_build_the_config_when_none_is_given():
    class Short(Table):
        default_max_steps = 3

    env = Short(size="paper", render=False)
    assert env.config.camera_size == (224, 224) and env.config.gel_size == (224, 224)
    env.reset(seed=0)
    hold = np.concatenate([[0.0, 0.0, 0.2], DOWN6, [0.05]]).astype(np.float32)
    truncated = [env.step(hold)[3] for _ in range(3)]
    assert truncated == [False, False, True]  # the class's default limit
    env.close()
    env = Short(size="small", render=False, max_episode_steps=5)
    assert env.config.camera_size == (96, 96) and env.config.max_episode_steps == 5
    env.close()
    given = SimConfig(camera_size=(32, 32), max_episode_steps=9)
    env = Short(config=given, size="paper")  # an explicit config wins over size
    assert env.config is given
    env.close()


def test_importing_gelfusion_loads_neither_torch_nor_mujoco():
    """`gelfusion --help` stays fast: registering the tasks must not import the heavy stacks."""
    import subprocess
    import sys

    code = "import sys, gelfusion; print('torch' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
