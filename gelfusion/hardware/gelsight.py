"""A camera-based GelSight on a webcam: border crop, resize, background calibration, live features.

The same `gelfusion.tactile` functions as the simulation run on the live frames: background
residual, contact mask (binarized residual), force proxy (mean of the mask) and the dynamic
channel (binarized frame difference: spatial mean and variance).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gelfusion import tactile
from gelfusion.errors import ConfigError, HardwareError
from gelfusion.hardware.camera import ThreadedCapture


@dataclass
class GelSightConfig:
    """Image processing of one sensor (pixels of the raw camera image)."""

    crop: tuple[int, int, int, int] = (0, 0, 0, 0)  # top, bottom, left, right border removed
    size: tuple[int, int] | None = None  # (H, W) after cropping; None keeps the cropped size
    background: str | None = None  # PNG written by `save_background`, loaded at start
    background_frames: int = 30  # no-contact frames averaged by `capture_background`
    residual_threshold: float = tactile.DEFAULT_RESIDUAL_THRESHOLD
    diff_threshold: float = tactile.DEFAULT_DIFF_THRESHOLD

    def __post_init__(self):
        self.crop = tuple(int(c) for c in self.crop)
        if len(self.crop) != 4 or min(self.crop) < 0:
            raise ConfigError(
                f"gelsight: crop {list(self.crop)} must be 4 non-negative pixel counts"
            )
        if self.size is not None:
            self.size = tuple(int(s) for s in self.size)
            if len(self.size) != 2 or min(self.size) < 1:
                raise ConfigError(f"gelsight: size {list(self.size)} must be [height, width] > 0")


class GelSight:
    """A `ThreadedCapture` whose frames are cropped and resized in the capture thread."""

    def __init__(self, capture: ThreadedCapture, config: GelSightConfig | None = None):
        self.capture = capture
        self.config = config or GelSightConfig()
        capture.transform = self.process
        self.background: np.ndarray | None = None
        # A configured but absent file is the state before the first calibration (`gelfusion
        # sensors --capture-background` writes it); features then lack the background part.
        if self.config.background and Path(self.config.background).exists():
            self.load_background(self.config.background)

    @property
    def buffer(self):
        return self.capture.buffer

    @property
    def name(self) -> str:
        return self.capture.name

    def start(self) -> GelSight:
        self.capture.start()
        return self

    def close(self) -> None:
        self.capture.close()

    def stats(self):
        return self.capture.stats()

    def __enter__(self) -> GelSight:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def process(self, rgb: np.ndarray) -> np.ndarray:
        """Raw (H, W, 3) uint8 -> cropped and resized (h, w, 3) uint8."""
        import cv2

        top, bottom, left, right = self.config.crop
        H, W = rgb.shape[:2]
        if top + bottom >= H or left + right >= W:
            raise HardwareError(
                f"{self.name}: crop {list(self.config.crop)} removes all of a {H}x{W} frame"
            )
        img = rgb[top : H - bottom, left : W - right]
        if self.config.size is not None and img.shape[:2] != self.config.size:
            h, w = self.config.size
            interp = cv2.INTER_AREA if h < img.shape[0] else cv2.INTER_LINEAR
            img = cv2.resize(img, (w, h), interpolation=interp)
        return np.ascontiguousarray(img)

    def capture_background(self, n: int | None = None, timeout: float = 10.0) -> np.ndarray:
        """Average of n new (processed) frames taken with nothing touching the gel."""
        n = n or self.config.background_frames
        frames, last = [], -1
        deadline = time.monotonic() + timeout
        while len(frames) < n:
            if time.monotonic() > deadline:
                raise HardwareError(
                    f"{self.name}: got {len(frames)}/{n} background frames in {timeout} s"
                )
            f = self.buffer.latest()
            if f is not None and f.index != last:
                frames.append(f.image.astype(np.float32))
                last = f.index
            else:
                time.sleep(0.002)
        self.background = np.clip(np.mean(frames, axis=0) + 0.5, 0, 255).astype(np.uint8)
        return self.background

    def save_background(self, path: str | Path) -> Path:
        import cv2

        if self.background is None:
            raise HardwareError(f"{self.name}: no background captured yet")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), cv2.cvtColor(self.background, cv2.COLOR_RGB2BGR)):
            raise HardwareError(f"{self.name}: cannot write background image {path}")
        return path

    def load_background(self, path: str | Path) -> np.ndarray:
        import cv2

        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ConfigError(f"{self.name}: background image {path} is missing or unreadable")
        bg = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.config.size is not None and bg.shape[:2] != self.config.size:
            raise ConfigError(
                f"{self.name}: background {path} is {bg.shape[0]}x{bg.shape[1]}, "
                f"the sensor's processed size is {self.config.size[0]}x{self.config.size[1]}"
            )
        self.background = bg
        return bg

    def features(self, frame: np.ndarray, previous: np.ndarray | None = None) -> dict[str, object]:
        """Live tactile signals of one processed frame: contact mask and force proxy (against the
        background), and the dynamic channel [mean, var] against the previous frame."""
        out: dict[str, object] = {}
        if self.background is not None:
            out["residual"] = tactile.residual(frame, self.background)
            out["contact_mask"] = tactile.binarized_residual(
                frame, self.background, self.config.residual_threshold
            )
            out["force_proxy"] = float(
                tactile.force_proxy(frame, self.background, self.config.residual_threshold)
            )
        if previous is not None:
            pair = np.stack([previous, frame])  # (2, H, W, 3)
            out["dynamic"] = tactile.dynamic_features(pair, self.config.diff_threshold)[0]
        return out
