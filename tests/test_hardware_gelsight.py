"""GelSight processing on a generated video: crop/resize, background capture + reload, features."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gelfusion.errors import ConfigError
from gelfusion.hardware.camera import ThreadedCapture
from gelfusion.hardware.gelsight import GelSight, GelSightConfig


def make_gel_video(path, n=40, fps=60.0):
    """120x160 frames: a 10 px black border around a flat gel; from frame 25 on, a bright blob
    (a contact) in the middle."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (160, 120))
    for i in range(n):
        img = np.zeros((120, 160, 3), np.uint8)
        img[10:110, 10:150] = (90, 120, 150)
        if i >= 25:
            cv2.circle(img, (80, 60), 25, (230, 230, 230), -1)
        writer.write(img)
    writer.release()
    return path


def test_frames_are_cropped_and_resized_in_the_capture_thread(tmp_path):
    gs = GelSight(
        ThreadedCapture(str(make_gel_video(tmp_path / "g.avi"))),
        GelSightConfig(crop=(10, 10, 10, 10), size=(50, 70)),
    )
    with gs.start():
        assert gs.capture.finished.wait(5.0)
    frame = gs.buffer.frames()[0].image
    assert frame.shape == (50, 70, 3)
    assert frame[:3, :3].mean() > 60  # the black border is gone


def test_background_is_averaged_saved_reloaded_and_gives_contact_features(tmp_path):
    cfg = GelSightConfig(crop=(10, 10, 10, 10), size=(50, 70), background_frames=10)
    gs = GelSight(ThreadedCapture(str(make_gel_video(tmp_path / "g.avi"))), cfg)
    with gs.start():
        bg = gs.capture_background(timeout=5.0)  # the first 10+ frames have no contact
        assert gs.capture.finished.wait(5.0)
    path = gs.save_background(tmp_path / "calib" / "bg.png")
    frames = [f.image for f in gs.buffer.frames()]
    reloaded = GelSight(
        ThreadedCapture(str(tmp_path / "g.avi")),
        GelSightConfig(size=(50, 70), background=str(path)),
    )
    np.testing.assert_array_equal(reloaded.background, bg)
    no_touch = reloaded.features(frames[5], previous=frames[4])
    touch = reloaded.features(frames[30], previous=frames[24])
    assert no_touch["force_proxy"] < 0.01 and touch["force_proxy"] > 0.1
    assert touch["contact_mask"].shape == (50, 70)
    assert (
        no_touch["dynamic"][0] < 0.01 < touch["dynamic"][0]
    )  # the contact appeared between frames


def test_background_of_the_wrong_size_is_rejected(tmp_path):
    assert cv2.imwrite(str(tmp_path / "bg.png"), np.zeros((10, 10, 3), np.uint8))
    video = make_gel_video(tmp_path / "g.avi", n=2)
    with pytest.raises(ConfigError, match="background .* is 10x10"):
        GelSight(
            ThreadedCapture(str(video)),
            GelSightConfig(size=(50, 70), background=str(tmp_path / "bg.png")),
        )
