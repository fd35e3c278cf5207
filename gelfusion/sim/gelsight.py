"""Simulated marker-less GelSight: penetration map -> elastomer spreading -> normals -> shading -> RGB.

The optical model follows Taxim (Si & Yuan, 2022): the gel's indentation is spread with a pyramid
of Gaussian blurs whose widths are fractions of the image width, re-imposing the contact core
after each level (the membrane cannot be deeper than the object, and drapes around it); surface
normals come from the height gradient; three coloured LEDs 120 degrees apart shade the normals
(Lambertian), and the change of shading is added to a background image of the undeformed gel, so
a flat gel reproduces the background exactly. Sensor noise is Gaussian per pixel.
"""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from gelfusion.errors import SimError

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
    # "default": the shipped image (lambert optics) or the real sensor's frame (taxim optics);
    # "taxim": the real background from the taxim package; or a path to an RGB image.
    background: str = "default"
    # "lambert": three LEDs over the normals (dependency-free); "taxim": Taxim's calibrated
    # per-bin polynomial lookup of a real GelSight (optional, needs `pip install taxim`).
    optics: str = "lambert"
    taxim_sensor: str = "gelsight"  # calibration folder in the taxim package (or "gelsight_mini")
    seed_offset: int = field(default=7919, repr=False)


def taxim_calibration(sensor: str = "gelsight") -> Path:
    """Folder of a calibration shipped by the MIT-licensed `taxim` package (optional extra)."""
    spec = importlib.util.find_spec("taxim")
    if spec is None or spec.origin is None:
        raise SimError(
            "GelSightConfig optics/background 'taxim' needs the taxim package: pip install taxim"
        )
    folder = Path(spec.origin).parent / "calib" / sensor
    if not (folder / "polycalib.npz").exists():
        raise SimError(f"{folder}: no taxim calibration {sensor!r} (expected polycalib.npz there)")
    return folder


def load_background(
    spec: str, height: int, width: int, taxim_sensor: str = "gelsight"
) -> np.ndarray:
    """uint8 (height, width, 3) background of the undeformed gel, resized from an RGB image."""
    if spec == "taxim":  # the real sensor's no-contact frame, RGB
        img = np.load(taxim_calibration(taxim_sensor) / "dataPack.npz")["f0"]
    else:
        path = ASSETS / "gel_background.png" if spec == "default" else Path(spec)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise SimError(
                f"{path}: cannot read the GelSight background image (expected an RGB PNG/JPEG)"
            )
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


class TaximOptics:
    """Taxim's calibrated optics: colour change per pixel from a table indexed by the surface
    slope (magnitude x direction bins), each entry a quadratic polynomial in the pixel position.

    The pad image is mapped onto the calibrated sensor's pixel grid; the flat-gel entry is
    subtracted so an untouched gel gives the background exactly.
    """

    def __init__(self, height: int, width: int, sensor: str = "gelsight"):
        folder = taxim_calibration(sensor)
        table = np.load(folder / "polycalib.npz")
        # (mag bin, dir bin, rgb, 6); taxim stores the channels as b, g, r under r, g, b names
        self.table = np.stack([table["grad_b"], table["grad_g"], table["grad_r"]], axis=2).astype(
            np.float32
        )
        self.bins = self.table.shape[0]
        full = json.loads((folder / "params.json").read_text())["sensor"]
        ys = np.arange(height, dtype=np.float32) * (full["h"] / height)
        xs = np.arange(width, dtype=np.float32) * (full["w"] / width)
        yy, xx = np.meshgrid(ys, xs, indexing="ij")
        self.features = np.stack(
            [xx * xx, yy * yy, xx * yy, xx, yy, np.ones_like(xx)], -1
        )  # (h, w, 6)
        flat_dir = int(np.floor(np.pi / (2 * np.pi / (self.bins - 1))))
        self.flat = self.features @ self.table[0, flat_dir].T  # (h, w, 3)

    def shade(
        self, slope_row: np.ndarray, slope_col: np.ndarray, y0: int = 0, x0: int = 0
    ) -> np.ndarray:
        """float (h, w, 3) grey-level change for slopes (dh/drow, dh/dcol) of a crop at (y0, x0)."""
        h, w = slope_row.shape
        mag = np.arctan(np.hypot(slope_row, slope_col))
        direction = np.where(mag > 0, np.arctan2(slope_row, slope_col), 0.0)
        i_mag = np.clip((mag / (0.5 * np.pi / (self.bins - 1))).astype(int), 0, self.bins - 1)
        i_dir = np.clip(
            ((direction + np.pi) / (2 * np.pi / (self.bins - 1))).astype(int), 0, self.bins - 1
        )
        feat = self.features[y0 : y0 + h, x0 : x0 + w]
        coeff = self.table[i_mag, i_dir]  # (h, w, 3, 6)
        return np.einsum("hwcf,hwf->hwc", coeff, feat) - self.flat[y0 : y0 + h, x0 : x0 + w]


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
        cfg = self.config
        if cfg.optics not in ("lambert", "taxim"):
            raise SimError(f"GelSightConfig.optics={cfg.optics!r}: expected 'lambert' or 'taxim'")
        self.taxim = TaximOptics(height, width, cfg.taxim_sensor) if cfg.optics == "taxim" else None
        bg = "taxim" if cfg.background == "default" and self.taxim is not None else cfg.background
        self.background = load_background(bg, height, width, cfg.taxim_sensor)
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

    def shade(self, height: np.ndarray, y0: int = 0, x0: int = 0) -> np.ndarray:
        """float (h, w, 3) change of colour relative to the flat gel (a crop at (y0, x0))."""
        dark = self.config.depth_gain * (height * 1e3)[..., None]  # (h, w, 1), grey levels
        if self.taxim is not None:
            slope_row, slope_col = np.gradient(height / self.pixel_m)
            return self.taxim.shade(slope_row, slope_col, y0, x0) - dark
        n = self.normals(height)
        lambert = n @ self.light_dirs.T - self.light_dirs[:, 2]  # (h, w, lights), 0 when flat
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
            img[y0:y1, x0:x1] += self.shade(spread(pen[y0:y1, x0:x1], self.sigmas_px), y0, x0)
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
