"""Behaviour of the simulated GelSight (gelfusion.sim.gelsight) pressed by probes in `PressRig`."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gelfusion import schema, tactile
from gelfusion.commands.sim_sensor import make_press_rig, press_sequence
from gelfusion.sim.gelsight import GelSightModel

REAL = (
    Path(__file__).parent / "fixtures" / "gelsight-real"
)  # a copy of shared/fixtures (MIT, Taxim)


@pytest.fixture(scope="module")
def rig():
    env = make_press_rig("sphere", "small")
    yield env
    env.close()


def _background(rig):
    obs, _ = rig.reset(seed=0)
    return obs[schema.GEL_LEFT], obs[schema.GEL_RIGHT]


def test_no_contact_gives_the_background_up_to_noise(rig):
    bg_left, _ = _background(rig)
    obs, _ = rig.press(-1e-3)
    res = tactile.residual(obs[schema.GEL_LEFT], rig.gel_models["left"].background) * 255
    noise = rig.config.gelsight.noise_std
    assert res.mean() < 2.0 * noise  # |N(0, s)| maxed over 3 channels has mean ~1.9 s
    assert float(tactile.force_proxy(obs[schema.GEL_LEFT], bg_left)) == 0.0
    assert not tactile.contact_mask(obs[schema.GEL_LEFT], bg_left).any()


def test_noise_free_flat_gel_renders_the_background_exactly():
    model = GelSightModel(32, 32, 0.024)
    np.testing.assert_array_equal(model.render(np.zeros((32, 32), np.float32)), model.background)


def test_deeper_sphere_gives_larger_contact_area_and_force_proxy(rig):
    bg, _ = _background(rig)
    areas, proxies, forces = [], [], []
    for depth in (0.4e-3, 0.8e-3, 1.2e-3, 1.6e-3):
        rig.press(depth)
        obs, info = rig.press(depth)
        areas.append(tactile.contact_area(tactile.contact_mask(obs[schema.GEL_LEFT], bg)))
        proxies.append(float(tactile.force_proxy(obs[schema.GEL_LEFT], bg)))
        forces.append(info["gel_left_force"])
    assert all(b > a for a, b in zip(areas, areas[1:])), areas
    assert all(b > a for a, b in zip(proxies, proxies[1:])), proxies
    assert all(b > a for a, b in zip(forces, forces[1:])), forces


@pytest.mark.parametrize("side", ["left", "right"])
def test_contact_blob_sits_where_the_object_touches(rig, side):
    bg = dict(zip(("left", "right"), _background(rig)))
    other = "right" if side == "left" else "left"
    x, z = 0.005, -0.004  # on the pad, off centre (TCP frame, m)
    rig.press(1.0e-3, side=side, x=x, z=z)
    obs, _ = rig.press(1.0e-3, side=side, x=x, z=z)
    mask = tactile.contact_mask(obs[f"gel_{side}_rgb"], bg[side])
    col, row = tactile.contact_centroid(mask)
    tcp, R = rig.tcp_pose()
    sign = 1.0 if side == "left" else -1.0
    touch = tcp + R @ np.array([x, sign * rig.width / 2, z])
    exp_col, exp_row = rig.pad_pixel(side, touch)
    assert abs(col - exp_col) < 1.5 and abs(row - exp_row) < 1.5
    assert abs(exp_col - 31.5) > 8 and abs(exp_row - 31.5) > 6  # really off centre
    assert not tactile.contact_mask(obs[f"gel_{other}_rgb"], bg[other]).any()


def test_dynamic_feature_spikes_at_contact_and_release_and_rests_during_hold(rig):
    rig.reset(seed=0)
    steps = (4, 2, 8, 2, 4)  # away, press in 2 control steps, hold, release in 2, away
    frames = np.stack([rig.press(float(d))[0][schema.GEL_LEFT] for d in press_sequence(1.2, steps)])
    mean = tactile.dynamic_features(frames)[:, 0]  # pair i compares frames i and i+1
    away, ramp, hold = steps[0], steps[1], steps[2]
    contact = mean[away - 1 : away + ramp - 1]
    steady = mean[away + ramp : away + ramp + hold - 1]
    release = mean[away + ramp + hold - 1 : away + ramp + hold + steps[3]]
    assert contact.max() > 1e-3 and release.max() > 1e-3, (contact, release)  # ~ the blob area
    assert steady.max() < 1e-4
    assert mean[: away - 1].max() < 1e-4 and mean[-steps[4] + 1 :].max() < 1e-4


def test_sim_ball_press_resembles_the_real_one():
    """Same 4 mm ball at the real press's depth: similar blob size and residual level."""
    meta = json.loads((REAL / "presses.json").read_text())
    R_ball = meta["ball_diameter_mm"] / 2
    mm_px = meta["mm_per_pixel"]
    real_bg = cv2.imread(str(REAL / "background.png"))[:, :, ::-1]
    real_size, real_res = [], []
    for p in meta["presses"]:
        frame = cv2.imread(str(REAL / p["file"]))[:, :, ::-1]
        mask = tactile.contact_mask(frame, real_bg)
        real_size.append(np.sqrt(mask.sum() / np.pi) * mm_px / R_ball)
        cx, cy = p["center_xy_px"]
        yy, xx = np.mgrid[: frame.shape[0], : frame.shape[1]]
        inside = (xx - cx) ** 2 + (yy - cy) ** 2 < p["radius_px"] ** 2
        real_res.append(np.median(tactile.residual(frame, real_bg)[inside]) * 255)
    r_contact = np.mean([p["radius_px"] for p in meta["presses"]]) * mm_px
    depth_mm = R_ball - np.sqrt(R_ball**2 - r_contact**2)  # sphere cap with the annotated radius

    rig = make_press_rig("sphere", "paper")
    bg = rig.reset(seed=0)[0][schema.GEL_LEFT]
    d = depth_mm * 1e-3
    for _ in range(3):  # the gel's compliance: push until the indentation reaches the real depth
        obs, info = rig.press(d)
        d += depth_mm * 1e-3 - float(info["gel_left_penetration"].max())
    obs, info = rig.press(d)
    rig.close()
    frame, pen = obs[schema.GEL_LEFT], info["gel_left_penetration"]
    mask = tactile.contact_mask(frame, bg)
    sim_size = np.sqrt(mask.sum() / np.pi) * rig.pad_size * 1e3 / frame.shape[0] / R_ball
    sim_res = np.median(tactile.residual(frame, bg)[pen > 0]) * 255
    assert 0.75 < sim_size / np.mean(real_size) < 1.33, (sim_size, np.mean(real_size))
    assert 0.67 < sim_res / np.mean(real_res) < 1.5, (sim_res, np.mean(real_res))


def test_sim_sensor_command_writes_the_figure(tmp_path, capsys):
    from gelfusion.cli import main

    out = tmp_path / "fig.png"
    assert (
        main(
            [
                "sim-sensor",
                "--press",
                "cube",
                "--depth",
                "1.0",
                "--size",
                "small",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert cv2.imread(str(out)) is not None
    assert "peak normal force" in capsys.readouterr().out


def test_sim_sensor_command_rejects_an_impossible_depth(capsys):
    from gelfusion.cli import main

    assert main(["sim-sensor", "--depth", "5"]) == 2
    assert "ConfigError: --depth 5.0" in capsys.readouterr().err


def _ball_cap(size: int, pad_m: float, depth: float, radius: float = 0.002) -> np.ndarray:
    """Penetration (m) of a sphere pressed `depth` into the centre of a square pad image."""
    yy, xx = (np.mgrid[:size, :size] - (size - 1) / 2) * (pad_m / size)
    return np.clip(depth - (xx**2 + yy**2) / (2 * radius), 0, None).astype(np.float32)


def test_taxim_optics_render_the_real_background_and_a_real_like_press():
    pytest.importorskip("taxim")  # the optional `taxim` extra; the default optics are tested above
    from gelfusion.sim.gelsight import GelSightConfig

    model = GelSightModel(224, 224, 0.024, GelSightConfig(optics="taxim"))
    real_bg = cv2.resize(
        cv2.imread(str(REAL / "background.png"))[:, :, ::-1],
        (224, 224),
        interpolation=cv2.INTER_AREA,
    )
    assert np.abs(model.background.astype(int) - real_bg).mean() < 1.0  # the same real sensor
    np.testing.assert_array_equal(model.render(np.zeros((224, 224), np.float32)), model.background)
    pen = _ball_cap(224, 0.024, 1.27e-3)
    res = tactile.residual(model.render(pen), model.background)[pen > 0] * 255
    assert 25 < np.median(res) < 60  # the real presses: 32-41 grey levels inside the contact
