"""Fragile chip picking: scenarios, breaking, the force-proxy success band, the experts."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from gelfusion.geometry import matrix_to_rot6d
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks import chip_pick
from gelfusion.sim.tasks.chip_pick import judge, scenarios, scene

ROT6D = np.asarray(matrix_to_rot6d(DOWN)).ravel()


@pytest.fixture(scope="module")
def env():
    e = chip_pick.ChipPickEnv(size="small")
    yield e
    e.close()


def grasp_width(env, sc: scenarios.Scenario, force: float) -> float:
    """Open-loop width command that squeezes `sc` with about `force` (uses its true stiffness)."""
    return sc.length - force * (env.grasp_compliance() + 1 / sc.stiffness)


def scripted(env, sc, width: float, release_xy=scene.PLATE_XY, max_steps=chip_pick.MAX_STEPS):
    """Hand-written pick: descend, close to `width`, lift, carry to `release_xy`, open. Final info."""
    obs, info = env.reset(options={"scenario": sc})
    start = obs["robot0_eef_pos"].astype(float)
    gz = env.chip_rest_z()
    grasp = np.array([start[0], start[1], gz])
    lifted = grasp + [0, 0, 0.06]
    over = np.array([release_xy[0], release_xy[1], gz + 0.06])
    low = np.array([release_xy[0], release_xy[1], scene.PLATE_TOP + 0.035])
    near = max(sc.length + 0.003, width)
    closing = [*np.linspace(0.08, near, 8), *np.linspace(near, width, 12)]  # fast, then gently
    plan = [(start + min(t / 6, 1) * (grasp - start), 0.08) for t in range(1, 12)]
    plan += [(grasp, w) for w in closing] + [(grasp, width)] * 3
    plan += [(grasp + min(t / 6, 1) * (lifted - grasp), width) for t in range(1, 10)]
    plan += [(lifted + min(t / 11, 1) * (over - lifted), width) for t in range(1, 15)]
    plan += [(over + min(t / 3, 1) * (low - over), width) for t in range(1, 7)]
    plan += [(low, 0.08)] * (max_steps - len(plan))
    for pos, w in plan:
        obs, _, terminated, truncated, info = env.step(np.concatenate([pos, ROT6D, [w]]))
        if terminated or truncated:
            break
    return info


def test_test_set_is_twenty_fixed_chips_each_half_covering_every_size_decile():
    a, b = scenarios.test_scenarios(), scenarios.test_scenarios()
    assert len(a) == 20 and a == b
    assert [s.seed for s in a] == list(range(9000, 9020))
    lo, hi = scenarios.LENGTH_RANGE
    for half in (a[:10], a[10:]):
        deciles = sorted(int((s.length - lo) / (hi - lo) * 10) for s in half)
        assert deciles == list(range(10))
    assert len({s.length for s in a}) == 20  # the second hypercube is new chips


def test_train_scenarios_are_seeded_and_span_the_stiffness_range():
    a = scenarios.train_scenarios(50, seed=0)
    assert a == scenarios.train_scenarios(50, seed=0) and a != scenarios.train_scenarios(50, seed=1)
    k = np.array([s.stiffness for s in a])
    assert k.min() < 800 and k.max() > 2000  # a 5x spread: no fixed width fits all chips


def test_in_band_grasp_delivered_to_the_plate_succeeds_and_proxy_tracks_force(env):
    sc = scenarios.test_scenarios()[3]
    info = scripted(env, sc, grasp_width(env, sc, judge.TARGET_FORCE))
    assert info["success"] and info["failure_mode"] is None, info["failure_mode"]
    assert abs(info["relative_force"] - 1) < judge.BAND
    assert not info["chip_broken"]


def test_squeezing_past_the_breaking_force_breaks_the_chip(env):
    sc = scenarios.test_scenarios()[0]
    info = scripted(env, sc, sc.length - 0.010)
    assert info["chip_broken"] and info["failure_mode"] == "broken" and not info["success"]
    assert info["done"] and info["step"] < 40  # ends at the crack, during the closing
    assert tuple(env.model.geom_rgba[env.facet_geoms[0]]) == pytest.approx(scene.BROKEN_RGBA)


def test_a_light_grasp_is_too_gentle_even_when_delivered(env):
    sc = scenarios.test_scenarios()[5]
    info = scripted(env, sc, grasp_width(env, sc, 0.6))
    assert not info["chip_broken"] and info["relative_force"] < 1 - judge.BAND
    assert info["failure_mode"] == "too_gentle"


def test_releasing_the_chip_off_the_plate_is_missed_plate(env):
    sc = scenarios.test_scenarios()[2]
    info = scripted(env, sc, grasp_width(env, sc, judge.TARGET_FORCE), release_xy=(-0.15, 0.0))
    assert not info["chip_broken"] and abs(info["relative_force"] - 1) < judge.BAND
    assert info["failure_mode"] == "missed_plate"


def test_gel_residual_grows_with_grip_force(env):
    sc = scenarios.test_scenarios()[7]
    env.reset(options={"scenario": sc})
    gz = env.chip_rest_z()
    for _ in range(11):
        obs, _, _, _, info = env.step(np.concatenate([[0, 0, gz], ROT6D, [sc.length + 0.004]]))
    forces, proxies = [], []
    for w in np.linspace(sc.length - 0.001, grasp_width(env, sc, 1.9), 6):
        obs, _, _, _, info = env.step(np.concatenate([[0, 0, gz], ROT6D, [w]]))
        forces.append(info["chip_force_left"])
        proxies.append(info["force_proxy"])
    assert np.all(np.diff(forces) > 0) and np.all(np.diff(proxies) > 0)


def test_unknown_gel_image_size_needs_a_measured_demo_proxy():
    from gelfusion.errors import SimError
    from gelfusion.sim.env import SimConfig

    with pytest.raises(SimError, match="demonstration force proxy for 80 px"):
        chip_pick.ChipPickEnv(config=SimConfig(gel_size=(80, 80)))
