"""Simulated marker-less GelSight: penetration map -> elastomer spreading -> normals -> shading -> RGB.

The optical model follows Taxim (Si & Yuan, 2022): the gel's indentation is spread with a pyramid
of Gaussian blurs whose widths are fractions of the image width, re-imposing the contact core
after each level (the membrane cannot be deeper than the object, and drapes around it); surface
normals come from the height gradient; three coloured LEDs 120 degrees apart shade the normals
(Lambertian), and the change of shading is added to a background image of the undeformed gel, so
a flat gel reproduces the background exactly. Sensor noise is Gaussian per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

ASSETS = Path(__file__).parent / "assets"
# Taxim's pyramid, sigma as fractions of the image width (coarse to fine).
TAXIM_SIGMAS = (0.0477, 0.0242, 0.0125, 0.0055, 0.0031, 0.0017)


@dataclass
class GelSightConfig:
    """Optical and elastic parameters of one simulated pad (same for left and right)."""

    max_indentation: float = 0.002  # m: penetration is clipped to [0, this] (gel thickness ~2-3 mm)
    sigmas: tuple[float, ...] = TAXIM_SIGMAS  # fractions of the image width
    light_elevation_deg: float = 30.0  # LEDs at the gel's rim shine in at a grazing angle
    light_azimuths_deg: tuple[float, float, float] = (90.0, 210.0, 330.0)
    # Colour of each LED (RGB, per unit of Lambertian change); red, green, blue as in GelSight.
    light_colors: tuple[tuple[float, float, float], ...] = (
        (1.0, 0.25, 0.2),
        (0.2, 1.0, 0.25),
        (0.25, 0.2, 1.0),
    )
    shading_gain: float = 75.0  # grey levels per unit change of n.l (matched to the real frames)
    # Uniform darkening per mm of indentation (the compressed membrane reflects less), so a flat
    # press over the whole pad still changes the image a little, as a real gel does.
    depth_gain: float = 12.0
    noise_std: float = 1.5  # grey levels, per pixel and channel (a webcam GelSight: ~1-2)
    background: str = "default"  # "default" (shipped image) or a path to an RGB image
    seed_offset: int = field(default=7919, repr=False)


def load_background(spec: str, height: int, width: int) -> np.ndarray:
    """uint8 (height, width, 3) background of the undeformed gel, resized from an RGB image."""
    from gelfusion.errors import SimError

    path = ASSETS / "gel_background.png" if spec == "default" else Path(spec)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SimError(
            f"{path}: cannot read the GelSight background image (expected an RGB PNG/JPEG)"
        )
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def spread(penetration: np.ndarray, sigmas_px: list[float]) -> np.ndarray:
    """Taxim's elastomer spreading: successive Gaussian blurs, re-imposing the contact core."""
    core = penetration > 0
    if not core.any():
        return penetration
    h = penetration
    for s in sigmas_px:
        if s < 0.3:  # below a third of a pixel the kernel is the identity
            continue
        h = cv2.GaussianBlur(h, (0, 0), sigmaX=s, borderType=cv2.BORDER_REPLICATE)
        h = np.where(core, penetration, h)
    # A last sub-pixel-ish smoothing removes the staircase of the re-imposed rim.
    return cv2.GaussianBlur(
        h, (0, 0), sigmaX=max(0.5, sigmas_px[-1]), borderType=cv2.BORDER_REPLICATE
    )


class GelSightModel:
    """Renders the pad image from a penetration map (metres, (h, w), 0 where the gel is untouched)."""

    def __init__(
        self, height: int, width: int, pad_size_m: float, config: GelSightConfig | None = None
    ):
        self.config = config or GelSightConfig()
        self.height, self.width = height, width
        self.pixel_m = pad_size_m / height  # metres per pixel (the view is pad_size_m tall)
        self.background = load_background(self.config.background, height, width)
        self._bg_float = self.background.astype(np.float32)
        self.sigmas_px = [s * width for s in self.config.sigmas]
        el = np.deg2rad(self.config.light_elevation_deg)
        az = np.deg2rad(np.asarray(self.config.light_azimuths_deg))
        # (3 lights, xyz): unit directions towards each LED
        self.light_dirs = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(3, np.sin(el))], -1
        ).astype(np.float32)
        self.light_colors = np.asarray(self.config.light_colors, dtype=np.float32)  # (lights, rgb)
        self._noise_bank: np.ndarray | None = None  # (16, h, w, 3) float32, made on first use

    def height_map(self, penetration: np.ndarray) -> np.ndarray:
        """Gel surface displacement (m) after clipping and elastomer spreading."""
        pen = np.clip(penetration.astype(np.float32), 0.0, self.config.max_indentation)
        return spread(pen, self.sigmas_px)

    def normals(self, height: np.ndarray) -> np.ndarray:
        """(h, w, 3) unit normals of the pressed gel surface seen from the camera (z towards it)."""
        gy, gx = np.gradient(height / self.pixel_m)  # dimensionless slopes
        # The membrane is pushed towards the camera by h: surface z = h(x, y) seen along -z.
        n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def shade(self, height: np.ndarray) -> np.ndarray:
        """float (h, w, 3) change of colour relative to the flat gel."""
        n = self.normals(height)
        lambert = n @ self.light_dirs.T - self.light_dirs[:, 2]  # (h, w, lights), 0 when flat
        dark = self.config.depth_gain * (height * 1e3)[..., None]  # (h, w, 1), grey levels
        return self.config.shading_gain * (lambert @ self.light_colors) - dark  # (h, w, rgb)

    def render(self, penetration: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """uint8 (h, w, 3) GelSight frame; `rng` adds sensor noise (None: noise-free)."""
        img = self._bg_float
        pen = np.clip(penetration.astype(np.float32), 0.0, self.config.max_indentation)
        rows, cols = np.nonzero(np.any(pen > 0, axis=1)), np.nonzero(np.any(pen > 0, axis=0))
        if rows[0].size:
            # Only the contact's neighbourhood changes: spread and shade a crop around it, with a
            # margin of 3.5 x the pyramid's combined blur (the rest is exactly the background).
            m = int(np.ceil(3.5 * np.sqrt(sum(s * s for s in self.sigmas_px)))) + 2
            y0, y1 = max(0, rows[0][0] - m), min(self.height, rows[0][-1] + m + 1)
            x0, x1 = max(0, cols[0][0] - m), min(self.width, cols[0][-1] + m + 1)
            img = img.copy()
            img[y0:y1, x0:x1] += self.shade(spread(pen[y0:y1, x0:x1], self.sigmas_px))
        if rng is not None and self.config.noise_std > 0:
            img = img + self._noise(rng)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _noise(self, rng: np.random.Generator) -> np.ndarray:
        """Per-pixel Gaussian noise, drawn from a fixed bank of frames (x 4 flips) by `rng`.

        Generating 224 x 224 x 3 normals per frame costs more than the rest of the sensor model;
        64 distinct patterns are indistinguishable from fresh noise for a policy.
        """
        if self._noise_bank is None:
            bank_rng = np.random.default_rng(self.config.seed_offset)
            shape = (16, self.height, self.width, 3)
            self._noise_bank = (
                bank_rng.standard_normal(shape, dtype=np.float32) * self.config.noise_std
            )
        i, flip = rng.integers(len(self._noise_bank)), rng.integers(4)
        return self._noise_bank[i, :: (1 - 2 * (flip & 1)), :: (1 - (flip & 2))]
