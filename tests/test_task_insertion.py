"""Peg insertion task: scene geometry, scenario sets, every outcome by hand-written actions, expert."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from gelfusion.errors import SimError
from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim import Outcome, SimConfig
from gelfusion.sim.env import DOWN, GRIPPER_XML, wrist_camera_quat
from gelfusion.sim.tasks.insertion import InsertionEnv, judge, scenarios, scene
from gelfusion.sim.tasks.insertion import expert as ex
from gelfusion.sim.tasks.insertion.expert import Expert
from gelfusion.sim.tasks.insertion.judge import InsertionProgress, PegState

ROT6D = np.asarray(matrix_to_rot6d(DOWN), dtype=np.float32).reshape(6)
GRASP_Z = 2 * scene.PEG_HALF_LENGTH - 0.008  # TCP height that holds the peg by its top
TIP_BELOW_TCP = GRASP_Z  # the peg's tip hangs this far below the TCP once held


@pytest.fixture(scope="module")
def env():
    e = gym.make("gelfusion/Insertion-v0", render=False)
    yield e
    e.close()


def scenario(**kw) -> scenarios.Scenario:
    base = dict(seed=1, category="fixed", peg_xy=(0.15, 0.0), box_xy=(-0.25, -0.25), box_yaw=0.0)
    return scenarios.Scenario(**{**base, **kw})


class Driver:
    """Hand-written actions: hold a TCP target and width for a number of control steps."""

    def __init__(self, env, sc: scenarios.Scenario):
        self.env = env
        self.obs, self.info = env.reset(options={"scenario": sc})
        self.done = False

    def hold(self, xyz, width: float, steps: int) -> dict:
        action = np.concatenate([np.asarray(xyz, np.float32), ROT6D, [width]]).astype(np.float32)
        for _ in range(steps):
            if self.done:
                break
            self.obs, _, terminated, truncated, self.info = self.env.step(action)
            self.done = terminated or truncated
        return self.info

    def pick(self, peg_xy) -> None:
        self.hold([*peg_xy, GRASP_Z + 0.05], 0.045, 8)
        self.hold([*peg_xy, GRASP_Z], 0.045, 10)
        self.hold([*peg_xy, GRASP_Z], 0.0175, 5)
        self.hold([*peg_xy, GRASP_Z + 0.1], 0.0175, 10)

    def carry_over(self, xy, tip_height: float) -> None:
        self.hold([*xy, scene.BOX_TOP + 0.04 + TIP_BELOW_TCP], 0.0175, 20)
        self.hold([*xy, scene.BOX_TOP + tip_height + TIP_BELOW_TCP], 0.0175, 12)

    def press_down(self, xy, to_tip_z: float, step: float = 0.0015) -> None:
        z = self.info["peg_tip"][2]
        while z > to_tip_z and not self.done:
            z -= step
            self.hold([*xy, z + TIP_BELOW_TCP], 0.0175, 1)


# --- scene and scenarios --------------------------------------------------------------------
def test_plate_boxes_cover_each_cell_except_its_hole():
    rng = np.random.default_rng(0)
    for _, (sides, inradius, rotation), frame_half in scene.HOLES.values():
        poly = scene.regular_polygon(sides, inradius, rotation)
        boxes = scene.holed_cell(poly, frame_half)
        pts = rng.uniform(-scene.CELL_HALF, scene.CELL_HALF, (3000, 2))
        covered = np.zeros(len(pts), bool)
        for c, half, yaw in boxes:
            local = (pts - c) @ scene.yaw_matrix(yaw)  # rows: points in the box frame
            covered |= np.all(np.abs(local) <= half, axis=1)
        edges = np.roll(poly, -1, axis=0) - poly
        cross = edges[:, 0] * (pts[:, None, 1] - poly[:, 1]) - edges[:, 1] * (
            pts[:, None, 0] - poly[:, 0]
        )
        in_hole = np.all(cross > 0, axis=1)
        assert not np.any(covered & in_hole), "a plate box reaches into the hole"
        assert np.all(covered | in_hole), "a gap in the plate outside the hole"


def test_round_hole_clearance_is_a_few_millimetres_and_distractors_admit_the_peg():
    assert 0.001 <= scene.CLEARANCE <= 0.003
    for name in ("square", "triangle"):
        assert scene.HOLES[name][1][1] > scene.PEG_RADIUS  # the peg fits: wrong_hole is physical


def test_test_scenarios_are_twelve_fixed_and_eight_random():
    scs = scenarios.test_scenarios()
    fixed = [s for s in scs if s.category == "fixed"]
    assert len(scs) == 20 and len(fixed) == 12 and sum(s.category == "random" for s in scs) == 8
    combos = {(s.params["peg_angle_deg"], s.params["box_rotation_deg"]) for s in fixed}
    assert combos == {(a, r) for a in (60, 0, -60) for r in (0, 90, 180, 270)}
    assert len({s.seed for s in scs}) == 20


def test_train_scenarios_follow_table2_and_the_one_third_contact_mix():
    scs = scenarios.train_scenarios(50, seed=0)
    counts = {
        c: sum(s.category == c for s in scs)
        for c in ("rot0", "rot90", "rot180", "rot270", "random")
    }
    assert counts == {"rot0": 10, "rot90": 10, "rot180": 10, "rot270": 10, "random": 10}
    assert sum(s.contact_corrected for s in scs) == 17
    for s in scs:
        if s.category != "random":
            assert np.allclose(s.box_xy, scenarios.TABLE2[int(s.category[3:])], atol=0.011)
        assert np.hypot(*s.peg_xy) <= 0.25 and scenarios._box_clear_of(s.peg_xy, s.box_xy)
        err = np.hypot(*s.align_error)
        assert (err > scene.CLEARANCE) == s.contact_corrected


def test_info_carries_privileged_state_and_the_outcome_only_at_the_end(env):
    d = Driver(env, scenario())
    for key in ("peg_tip", "peg_box_force", "gripper_box_force", "held", "target_hole", "progress"):
        assert key in d.info
    assert "success" not in d.info
    d.pick(scenario().peg_xy)
    assert d.info["progress"]["phase"] == "transport" and "success" not in d.info


# --- outcomes by hand-written actions --------------------------------------------------------
def test_aligned_insertion_and_release_succeeds(env):
    sc = scenario()
    d = Driver(env, sc)
    hole = d.info["target_hole"]
    d.pick(sc.peg_xy)
    d.carry_over(hole, 0.01)
    d.press_down(hole, scene.BOX_TOP - judge.INSERT_DEPTH - 0.004, step=0.003)
    info = d.hold([*hole, d.info["peg_tip"][2] + TIP_BELOW_TCP], 0.045, 6)
    assert info.get("success") is True and info["failure_mode"] is None


def test_pressing_on_the_rim_is_a_continuous_collision(env):
    sc = scenario()
    d = Driver(env, sc)
    beside = d.info["target_hole"] + np.array([0.004, 0.0])  # 4 mm off: the tip lands on the rim
    d.pick(sc.peg_xy)
    d.carry_over(beside, 0.01)
    d.press_down(beside, scene.BOX_TOP - 0.01)
    assert d.info.get("failure_mode") == "continuous_collision" and not d.info["success"]


def test_hitting_the_box_away_from_the_hole_is_a_transition_collision(env):
    sc = scenario()
    d = Driver(env, sc)
    d.pick(sc.peg_xy)
    solid = scene.hole_centres(sc.box_xy, sc.box_yaw)["round"] + np.array([0.08, 0.08])
    d.carry_over(solid, 0.01)
    d.press_down(solid, scene.BOX_TOP - 0.01, step=0.003)
    assert d.info.get("failure_mode") == "transition_collision"


def test_lowering_into_a_distractor_is_wrong_hole(env):
    sc = scenario(box_yaw=np.pi / 2)
    d = Driver(env, sc)
    square = scene.hole_centres(sc.box_xy, sc.box_yaw)["square"]
    d.pick(sc.peg_xy)
    d.carry_over(square, 0.01)
    d.press_down(square, scene.BOX_TOP - 0.015, step=0.003)
    assert d.info.get("failure_mode") == "wrong_hole"


def test_opening_the_gripper_in_the_air_is_a_grasp_failure(env):
    sc = scenario()
    d = Driver(env, sc)
    d.pick(sc.peg_xy)
    assert d.info["progress"]["lifted"] and d.info["held"]
    d.hold([*sc.peg_xy, GRASP_Z + 0.1], 0.045, judge.DROP_STEPS + 10)
    assert d.info.get("failure_mode") == "grasp_failure"


# --- the judge on plain state ----------------------------------------------------------------
def held_state(tip, force=0.0, held=True, width=0.017) -> PegState:
    return PegState(
        peg_tip=np.asarray(tip, float),
        peg_axis=np.array([0.0, 0.0, 1.0]),
        held=held,
        peg_box_force=force,
        time_over_limit=0.1 if force > judge.FORCE_LIMIT else 0.0,
        gripper_box_force=0.0,
        gripper_width=width,
    )


def run_judge(states) -> InsertionProgress:
    p = InsertionProgress.start(scenario())
    for s in states:
        p = judge.judge(p, s)
    return p


def test_force_over_the_limit_only_briefly_is_tolerated_but_sustained_is_not():
    rim = np.array([*(InsertionProgress.start(scenario()).target + [0.003, 0.0]), scene.BOX_TOP])
    brief = [held_state(rim + [0, 0, 0.1]), held_state(rim, force=5.0), held_state(rim, force=0.5)]
    p = run_judge(brief)  # lifted, a brief push on the rim, eased off
    assert not p.outcome.done and p.touched and p.outcome.phase == "align"
    p = run_judge(brief + [held_state(rim, force=5.0)] * 3)
    assert p.outcome.failure_mode == "continuous_collision"


def test_forceful_insertion_is_a_failure_even_if_the_peg_ends_in_the_hole():
    top = np.array([*InsertionProgress.start(scenario()).target, scene.BOX_TOP])
    states = [held_state(top + [0, 0, 0.1])]
    states += [held_state(top + [0.002, 0, z], force=8.0) for z in (0.0, -0.001, -0.002)]
    states += [held_state(top + [0, 0, -0.03], held=False, width=0.045)]
    p = run_judge(states)
    assert p.outcome == Outcome(True, False, "continuous_collision", "align")


def test_judge_is_pure_and_a_clean_release_in_the_hole_succeeds():
    top = np.array([*InsertionProgress.start(scenario()).target, scene.BOX_TOP])
    states = [held_state(top + [0, 0, 0.1]), held_state(top + [0, 0, -0.03])]
    before = run_judge(states)
    after = judge.judge(before, held_state(top + [0, 0, -0.03], held=False, width=0.045))
    assert not before.outcome.done and before.outcome.phase == "insert"  # unchanged by the call
    assert after.outcome == Outcome(True, True, None, "release")


# --- the scripted expert ---------------------------------------------------------------------
def run_expert(env, sc, privileged=True) -> tuple[dict, Expert]:
    expert = Expert(privileged_contact=privileged, seed=0)
    obs, info = env.reset(options={"scenario": sc})
    expert.reset(env)
    for _ in range(env.unwrapped.max_steps):
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        if terminated or truncated:
            break
    return info, expert


def test_expert_succeeds_by_vision_alone_and_by_contact_correction(env):
    scs = scenarios.test_scenarios()
    for sc in (scs[0], scs[2], scs[17]):  # visual, contact-corrected, random contact-corrected
        info, expert = run_expert(env, sc)
        assert info.get("success") is True, (sc, info.get("failure_mode"))
        assert (expert.corrections > 0) == sc.contact_corrected


def test_expert_lowers_onto_the_hole_without_hovering(env):
    """From the carry to the rim the target only waits while the arm is still coming over the
    estimate: once the arm is within ALIGN_TOL of it, every step lowers it (by INSERT_STEP), and
    the tip passes the rim 16 steps after the carry's end. (The earlier align waited on a 0.5 mm
    tip error and a settled arm: 23 steps of hover whose end no image shows, 29 to the rim.)"""
    sc = scenarios.test_scenarios()[0]  # visual alignment: straight in
    expert = Expert(seed=0)
    obs, info = env.reset(options={"scenario": sc})
    expert.reset(env)
    lowering, waits, over = 0, 0, []
    for _ in range(env.unwrapped.max_steps):
        z_before, phase = expert.target[2], expert.phase
        action = expert.act(obs, info)
        if expert.phase in ("align", "insert") and phase in ("lower", "align", "insert"):
            lowering += 1
            goal = expert._tcp_for_tip(expert.hole_estimate, scene.BOX_TOP + 0.004)
            arm_over = np.linalg.norm(env.unwrapped.tcp_pose()[0][:2] - goal[:2]) < ex.ALIGN_TOL
            if arm_over:
                over.append(z_before - action[2])
            else:
                waits += 1
        obs, _, terminated, truncated, info = env.step(action)
        if lowering and info["peg_tip"][2] < scene.BOX_TOP or terminated or truncated:
            break
    assert lowering and info["peg_tip"][2] < scene.BOX_TOP, "the tip never passed the rim"
    assert lowering <= 18 and waits <= 6, (lowering, waits)
    # every step over the estimate goes down (the last of align stops on the goal's height)
    assert len(over) >= 8 and min(over) > 0.0004, over
    assert np.median(over) == pytest.approx(ex.INSERT_STEP, abs=1e-6), over


def _pressed_run(env, sc, rim_dwell: int) -> tuple[dict, list[float], list[float]]:
    """Run the expert; (final info, peg-box force and target-below-TCP of each step before the
    first back-off)."""
    expert = Expert(seed=0, rim_dwell=rim_dwell)
    obs, info = env.reset(options={"scenario": sc})
    expert.reset(env)
    forces, below = [], []
    for _ in range(env.unwrapped.max_steps):
        action = expert.act(obs, info)
        if not expert.corrections:
            below.append(float(env.unwrapped.tcp_pose()[0][2] - action[2]))
        obs, _, terminated, truncated, info = env.step(action)
        if not expert.corrections:
            forces.append(float(info["peg_box_force"]))
        if terminated or truncated:
            break
    return info, forces, below


def test_rim_dwell_holds_a_light_press_on_the_rim_before_the_correction(env):
    """With `rim_dwell=5` the demonstration holds the peg pressed on the rim for five more steps,
    under the force limit, and still inserts; with 0 the expert backs off on the first touch."""
    sc = scenarios.test_scenarios()[2]  # contact-corrected
    at_once, f0, _ = _pressed_run(env, sc, 0)
    dwelt, f5, below = _pressed_run(env, sc, 5)
    assert at_once.get("success") is True and dwelt.get("success") is True, dwelt
    pressed0 = sum(f > 0.8 for f in f0)
    assert pressed0 <= 1 and sum(f > 0.8 for f in f5) >= pressed0 + 5
    # after the impact of the first touch, five steps pressed under the force limit
    assert min(f5[-5:]) > 0.8 and max(f5[-5:]) < judge.FORCE_LIMIT
    assert max(below[-5:]) <= 0.0011  # the held target stays 1 mm below the TCP


def test_rim_dwell_must_be_a_non_negative_number_of_steps():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="rim_dwell"):
            Expert(rim_dwell=bad)


def test_expert_without_touch_presses_on_the_rim_and_fails(env):
    info, _ = run_expert(env, scenarios.test_scenarios()[2], privileged=False)
    assert info.get("success") is False and info["failure_mode"] == "continuous_collision"


def _in_wrist_view(u, point) -> bool:
    """Whether a world point projects inside the wrist camera's image (pinhole, square pixels)."""
    cam = u.wrist_cam
    v = u.data.cam_xmat[cam].reshape(3, 3).T @ (np.asarray(point) - u.data.cam_xpos[cam])
    if v[2] >= 0:  # behind the camera (it looks along its -z)
        return False
    f = 1.0 / np.tan(np.deg2rad(u.model.cam_fovy[cam]) / 2)
    return bool(max(abs(f * v[0] / v[2]), abs(f * v[1] / v[2])) < 1.0)


def _expert_counts(config: SimConfig, scs, phases, hit) -> list[int]:
    """[steps where `hit(env, info)`, steps] over the expert's steps in `phases` on `scs`."""
    e = gym.make("gelfusion/Insertion-v0", render=False, config=config)
    u, expert, counts = e.unwrapped, Expert(), [0, 0]
    for sc in scs:
        obs, info = e.reset(options={"scenario": sc})
        expert.reset(e)
        for _ in range(150):
            if expert.phase in phases:
                counts[0] += bool(hit(u, info))
                counts[1] += 1
            obs, _, term, trunc, info = e.step(expert.act(obs, info))
            if term or trunc:
                break
    e.close()
    return counts


def test_wrist_camera_sees_the_target_hole_while_the_peg_is_carried():
    """The wide wrist lens: the hole is in view as the peg is lifted and carried (a 90-degree lens
    sees it in about half of those steps), so where to carry it can be read from the image."""
    seen = {}
    for fovy in (None, 90.0):
        config = SimConfig(render=False, max_episode_steps=150, wrist_fovy_deg=fovy)
        seen[fovy] = _expert_counts(
            config,
            scenarios.train_scenarios(50, 0)[:10],
            ("lift", "transport"),
            lambda u, info: _in_wrist_view(u, (*info["target_hole"], scene.BOX_TOP)),
        )
    e = gym.make("gelfusion/Insertion-v0", render=False, config=config)
    assert e.unwrapped.model.cam_fovy[e.unwrapped.wrist_cam] == 90.0  # the override wins
    e.close()
    assert seen[None][1] > 100 and seen[None][0] >= 0.9 * seen[None][1]
    assert seen[90.0][0] < 0.7 * seen[90.0][1]


def _unhidden(u, point) -> bool:
    """`point` in the wrist camera's view with no geom between the camera and it."""
    if not _in_wrist_view(u, point):
        return False
    cam, geom = u.wrist_cam, np.zeros(1, np.int32)
    start = u.data.cam_xpos[cam].copy()
    ray = np.asarray(point, float) - start
    dist = float(np.linalg.norm(ray))
    hit = mujoco.mj_ray(u.model, u.data, start, ray / dist, None, 1, -1, geom)
    return hit < 0 or hit > dist - 1e-5


def _opening_seen(u, info) -> bool:
    """A third or more of 9 points over the hole's opening unhidden from the wrist camera."""
    ring = 0.7 * scene.HOLE_INRADIUS * np.exp(1j * np.arange(8) * np.pi / 4)
    top = scene.BOX_TOP + 1e-4
    points = [(*(info["target_hole"] + [z.real, z.imag]), top) for z in [0, *ring]]
    return sum(_unhidden(u, q) for q in points) >= 3


def test_a_wrist_camera_turned_from_the_gripper_sees_the_hole_past_it_as_the_peg_is_lifted():
    """gripper.xml's camera looks 20 degrees back toward the gripper's axis, and its wrist and palm
    stand in front of the hole while the peg is lifted; turned 20 degrees the other way it sees
    the hole in more of the lift's steps (benchmarks/hole_occlusion.py)."""
    scs = scenarios.train_scenarios(50, 0)[::5]  # every box rotation and corner
    seen = {
        tilt: _expert_counts(
            SimConfig(render=False, max_episode_steps=150, wrist_tilt_deg=tilt),
            scs,
            ("lift",),
            _opening_seen,
        )
        for tilt in (None, -20.0)
    }
    assert seen[None][1] == seen[-20.0][1] > 100  # the same expert steps (the camera is not felt)
    assert seen[-20.0][0] >= seen[None][0] + 8  # measured: 39 and 29 of 130


def _xml_wrist_quat() -> np.ndarray:
    m = mujoco.MjModel.from_xml_path(str(GRIPPER_XML))
    return m.cam_quat[m.camera("wrist").id]


def test_wrist_camera_tilt_is_the_tasks_unless_configured():
    e = gym.make("gelfusion/Insertion-v0", render=False)
    u = e.unwrapped  # the task's tilt is gripper.xml's own mount, left as compiled
    assert InsertionEnv.wrist_tilt_deg is None
    np.testing.assert_array_equal(u.model.cam_quat[u.wrist_cam], _xml_wrist_quat())
    np.testing.assert_allclose(u.model.cam_quat[u.wrist_cam], wrist_camera_quat(20.0), atol=1e-4)
    e.close()
    e = gym.make(
        "gelfusion/Insertion-v0", render=False, config=SimConfig(render=False, wrist_tilt_deg=-20.0)
    )
    u = e.unwrapped
    np.testing.assert_allclose(u.model.cam_quat[u.wrist_cam], wrist_camera_quat(-20.0))
    e.close()
    with pytest.raises(SimError, match="wrist_tilt_deg=95"):
        InsertionEnv(config=SimConfig(render=False, wrist_tilt_deg=95.0))


def test_wrist_field_of_view_is_the_tasks_unless_configured():
    e = gym.make("gelfusion/Insertion-v0", render=False)
    u = e.unwrapped
    assert u.model.cam_fovy[u.wrist_cam] == pytest.approx(InsertionEnv.wrist_fovy_deg)
    e.close()
    with pytest.raises(SimError, match="wrist_fovy_deg=180"):
        InsertionEnv(config=SimConfig(render=False, wrist_fovy_deg=180.0))
