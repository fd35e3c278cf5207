"""gelfusion.tactile on real GelSight frames (shared fixture: 4 mm ball presses, annotated circles)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from gelfusion import tactile

REAL = (
    Path(__file__).parent / "fixtures" / "gelsight-real"
)  # a copy of shared/fixtures (MIT, Taxim)


def _rgb(name: str) -> np.ndarray:
    return cv2.imread(str(REAL / name))[:, :, ::-1].copy()


@pytest.fixture(scope="module")
def real():
    meta = json.loads((REAL / "presses.json").read_text())
    bg = _rgb("background.png")
    presses = [(_rgb(p["file"]), p) for p in meta["presses"]]
    return meta, bg, presses, [tactile.contact_mask(f, bg) for f, _ in presses]


def _disc(shape, p, scale=1.0):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    cx, cy = p["center_xy_px"]
    return (xx - cx) ** 2 + (yy - cy) ** 2 < (scale * p["radius_px"]) ** 2


def test_contact_mask_finds_each_annotated_press_centre(real):
    _, bg, presses, masks = real
    for (_frame, p), mask in zip(presses, masks):
        cx, cy = tactile.contact_centroid(mask)
        err = np.hypot(cx - p["center_xy_px"][0], cy - p["center_xy_px"][1])
        assert err < 8.0, (p["file"], err)  # < 1.3% of the 640 px width; mean error is ~3 px


def test_contact_mask_covers_the_annotated_circle_within_a_halo(real):
    _, bg, presses, masks = real
    for (_frame, p), mask in zip(presses, masks):
        disc = _disc(mask.shape, p)
        assert mask[disc].mean() > 0.95, p["file"]  # the whole contact, including its flat centre
        assert mask.sum() < 2.0 * disc.sum(), p["file"]  # and a halo, not the whole gel
        assert not mask[~_disc(mask.shape, p, 2.0)].any(), p["file"]


def test_no_contact_residual_is_at_the_noise_level(real):
    _, bg, presses, _ = real
    for frame, p in presses:
        far = ~_disc(frame.shape, p, 2.0)  # the gel away from the press
        res = tactile.residual(frame, bg)[far] * 255
        assert np.median(res) < 7.0, p["file"]  # lighting drift + webcam noise of a few levels
        assert tactile.binarized_residual(frame, bg)[far].mean() < 0.01, p["file"]
    assert not tactile.contact_mask(bg, bg).any()
    assert float(tactile.force_proxy(bg, bg)) == 0.0


def test_force_proxy_orders_presses_by_deformation(real):
    """Scaling a real press's deformation (frame - background) up orders the proxy the same way."""
    _, bg, presses, _ = real
    b = bg.astype(np.float32)
    for frame, p in presses[:3]:
        proxies = [
            float(tactile.force_proxy(np.clip(b + a * (frame - b), 0, 255).astype(np.uint8), bg))
            for a in (0.25, 0.5, 0.75, 1.0)
        ]
        assert all(y > x for x, y in zip(proxies, proxies[1:])), (p["file"], proxies)
    # and every real press reads far above the no-contact level
    assert min(float(tactile.force_proxy(f, bg)) for f, _ in presses) > 0.04


def test_force_proxy_is_the_mean_of_the_binarized_residual(real):
    _, bg, presses, _ = real
    frame = presses[0][0]
    assert float(tactile.force_proxy(frame, bg)) == pytest.approx(
        tactile.binarized_residual(frame, bg).mean()
    )


def test_dynamic_features_of_a_real_press_sequence_spike_at_contact(real):
    """background, background, press, press, background: F_dyn mean > 0 only where frames change."""
    _, bg, presses, _ = real
    press = presses[0][0]
    seq = np.stack([bg, bg, press, press, bg])
    mean = tactile.dynamic_features(seq)[:, 0]
    assert mean[0] == 0.0 and mean[2] == 0.0
    assert mean[1] > 0.01 and mean[3] > 0.01
    torch_seq = torch.from_numpy(seq).permute(0, 3, 1, 2).float() / 255
    np.testing.assert_allclose(
        tactile.dynamic_features(torch_seq).numpy(), tactile.dynamic_features(seq), atol=1e-3
    )


def test_contact_mask_accepts_torch_frames(real):
    _, bg, presses, _ = real
    frame = presses[0][0]
    t = lambda x: torch.from_numpy(x).permute(2, 0, 1).float() / 255  # noqa: E731
    np.testing.assert_array_equal(
        tactile.contact_mask(t(frame), t(bg)), tactile.contact_mask(frame, bg)
    )


def test_contact_geometry_locates_each_annotated_press(real):
    """F_con's centroid lands on the press (within the halo) and is 0 for the untouched gel."""
    meta, bg, presses, _ = real
    h, w = bg.shape[:2]
    for frame, p in presses:
        area, u, v = tactile.contact_geometry(frame, bg)
        cx, cy = p["center_xy_px"]
        assert abs(u - (2 * cx / (w - 1) - 1)) < 0.1 and abs(v - (2 * cy / (h - 1) - 1)) < 0.1
        disc = np.pi * p["radius_px"] ** 2 / (h * w)
        assert disc < area < 3 * disc  # the press and its shading halo, not the whole pad
    np.testing.assert_array_equal(tactile.contact_geometry(bg, bg), np.zeros(3, np.float32))


def test_contact_geometry_tells_left_from_right_in_torch_too(real):
    _, bg, presses, _ = real
    t = lambda x: torch.from_numpy(x).permute(2, 0, 1).float() / 255  # noqa: E731
    batch = torch.stack([t(f) for f, _ in presses])  # (N, 3, H, W)
    out = tactile.contact_geometry(batch, t(bg))
    expected = np.stack([tactile.contact_geometry(f, bg) for f, _ in presses])
    np.testing.assert_allclose(out.numpy(), expected, atol=0.01)  # boundary pixels round apart
    mirrored = tactile.contact_geometry(batch.flip(-1), t(bg).flip(-1))
    torch.testing.assert_close(mirrored[:, 1], -out[:, 1], atol=1e-5, rtol=0)
