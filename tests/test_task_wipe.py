"""The wiping task: outcomes of hand-written passes, the expert on slopes, scenario sets, sensing."""

from __future__ import annotations

import numpy as np
import pytest

from gelfusion import tactile
from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks import wipe
from gelfusion.sim.tasks.wipe import Expert, WipeEnv
from gelfusion.sim.tasks.wipe.judge import ERASE_FORCE, RESIDUAL_LIMIT
from gelfusion.sim.tasks.wipe.scenarios import TABLE1, Scenario, wipe_path
from gelfusion.sim.tasks.wipe.scene import FELT_BOTTOM, GRIP_WIDTH

ROT6D = np.asarray(matrix_to_rot6d(DOWN)).reshape(-1)


@pytest.fixture(scope="module")
def env():
    e = WipeEnv(render=False)
    yield e
    e.close()


def line_scenario(**kw) -> Scenario:
    """A straight middle line on a level board at a known height."""
    base = dict(seed=7, category="line", region="middle", board_height=0.06, board_pitch=0.0)
    return Scenario(**{**base, "start_gap": 0.04, "ink_x0": -0.2, "ink_length": 0.4, **kw})


def hand_pass(env, sc: Scenario, depth: float, open_at_x=None, stop_at_x=None, flat=False):
    """Scripted pass with the true board height: hover over the ink's left end, go to `depth`
    (m below the surface, negative = above it), then sweep right at 5 cm/s. `flat`: keep the
    height of the start all along (ignore the slope). Returns the last info."""
    obs, info = env.reset(seed=0, options={"scenario": sc})
    xs = np.arange(-0.35, 0.4, 0.005)
    ys = wipe_path(env.ink_xy, xs)
    x = env.ink_start_x - 0.035
    plan = [(x, 0.02 - 0.004 * k) for k in range(20)]  # (board x, felt height above the surface)
    plan += [(x, -depth)] * 10
    while x < env.ink_end_x + 0.1:
        x += 0.005
        plan.append((x, -depth))
    for x, h in plan:
        p = env.board_point(np.array([x, np.interp(x, xs, ys)]))
        z = env.surface_height(plan[0][0] if flat else x) + FELT_BOTTOM + max(h, -depth)
        width = 0.05 if open_at_x is not None and x >= open_at_x else GRIP_WIDTH
        if stop_at_x is not None and x >= stop_at_x:
            z += 0.02
        obs, _, terminated, truncated, info = env.step(np.r_[p[0], p[1], z, ROT6D, width])
        if terminated or truncated:
            return info
    raise AssertionError("the pass did not end the episode")


def test_pressing_pass_in_the_working_band_erases_the_line(env):
    info = hand_pass(env, line_scenario(), depth=0.006)
    assert info["success"] and info["failure_mode"] is None and info["phase"] == "wiped"
    assert info["ink_remaining"] <= RESIDUAL_LIMIT


def test_hovering_1cm_above_the_board_is_floating(env):
    info = hand_pass(env, line_scenario(), depth=-0.01)
    assert not info["success"] and info["failure_mode"] == "floating"
    assert info["ink_remaining"] == pytest.approx(info["ink_total"])
    assert info["phase"] == "approach"  # the felt never reached the board


def test_touching_below_the_erase_force_leaves_the_ink_floating(env):
    info = hand_pass(env, line_scenario(), depth=0.0015)  # ~2 N: touching, not erasing
    assert info["failure_mode"] == "floating" and info["phase"] == "contact"
    assert 0.0 < info["peak_force"] < ERASE_FORCE


def test_pushing_3cm_into_the_board_is_overpressure(env):
    info = hand_pass(env, line_scenario(), depth=0.03)
    assert not info["success"] and info["failure_mode"] == "overpressure"


def test_opening_the_gripper_mid_pass_loses_the_eraser_as_overpressure(env):
    info = hand_pass(env, line_scenario(), depth=0.006, open_at_x=0.0)
    assert info["failure_mode"] == "overpressure"


def test_lifting_halfway_leaves_more_than_10cm_floating(env):
    info = hand_pass(env, line_scenario(), depth=0.006, stop_at_x=0.05)
    assert info["failure_mode"] == "floating" and info["phase"] == "wipe"
    assert 0.1 < info["ink_remaining"] < info["ink_total"]


def test_sloped_board_fixed_height_pass_fails_while_the_expert_follows_it(env):
    sc = line_scenario(board_pitch=np.deg2rad(1.0), ink_x0=-0.22, ink_length=0.42)
    assert hand_pass(env, sc, depth=0.006, flat=True)["failure_mode"] == "overpressure"
    sc = line_scenario(board_pitch=np.deg2rad(-1.0), ink_x0=-0.22, ink_length=0.42)
    assert hand_pass(env, sc, depth=0.006, flat=True)["failure_mode"] == "floating"
    obs, info = env.reset(seed=0, options={"scenario": sc})
    expert = Expert(privileged_contact=True)
    expert.reset(env)
    while True:
        obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
        if terminated or truncated:
            break
    assert info["success"]


def test_test_set_is_15_lines_in_three_regions_and_5_shapes():
    scs = wipe.test_scenarios()
    assert len(scs) == 20
    lines = [s for s in scs if s.category == "line"]
    assert len(lines) == 15 and {s.region for s in lines} == {"top", "middle", "bottom"}
    assert sum(s.category == "shape" for s in scs) == 5
    assert len({round(s.start_gap, 4) for s in scs}) == 20  # initial height varies per trial
    assert len({round(s.board_height, 4) for s in scs}) == 20


def test_50_training_scenarios_follow_table_1():
    scs = wipe.train_scenarios(50, seed=0)
    counts = {}
    for s in scs:
        counts[(s.category, s.region)] = counts.get((s.category, s.region), 0) + 1
    assert counts == TABLE1


def test_gel_image_shows_more_contact_the_harder_the_eraser_presses():
    e = WipeEnv(size="small")
    try:
        sc = line_scenario()
        e.reset(seed=0, options={"scenario": sc})
        background = e.gel_models["left"].background
        x = -0.27  # left of the ink: pressing here erases nothing
        p = e.board_point(np.array([x, 0.0]))
        proxies, forces = [], []
        for depth in (-0.01, 0.003, 0.007):
            z = e.surface_height(x) + FELT_BOTTOM - depth
            for _ in range(8):
                obs, _, _, _, info = e.step(np.r_[p[0], p[1], z, ROT6D, GRIP_WIDTH])
            proxies.append(tactile.force_proxy(obs["gel_left_rgb"], background))
            forces.append(info["board_force"])
    finally:
        e.close()
    assert forces[0] == 0.0 and forces[1] > 2.0 and forces[2] > forces[1] + 2.0
    assert proxies[0] < proxies[1] < proxies[2]
