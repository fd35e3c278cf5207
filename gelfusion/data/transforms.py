"""Image resizing and augmentation, and the observation stacking that eval/deployment share with
the dataset, so that a policy sees the same pixels in training (eval mode) and on the robot.

Wrist camera, training: one random crop (0.95 of each side) + resize back, then colour jitter
(brightness .3, contrast .4, saturation .5, hue .08), the same for all T frames of a window.
Tactile, training: the same random crop + resize for all frames of a window (independent for the
left and right sensor: a small mounting shift of the gel in the image) and **no colour jitter**:
the dynamic channel binarises |grey(I_t) - grey(I_{t-1})| at 15/255, and contrast or brightness
jitter rescales those differences across the threshold, while the GelSight's own LEDs make its
illumination a property of the sensor, not of the scene. A crop shared by both frames commutes
with the frame difference (up to resampling), so the dynamic features survive it.
Evaluation and deployment: centre crop with the same ratio + resize (no randomness).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from gelfusion.errors import ConfigError, ObservationError
from gelfusion.schema import SCHEMA, TACTILE_KEYS


@dataclass
class Augmentation:
    """Training-time image augmentation parameters (wrist camera; tactile gets the crop only)."""

    crop_ratio: float = 0.95  # side of the random crop relative to the image (1.0: no crop)
    brightness: float = 0.3
    contrast: float = 0.4
    saturation: float = 0.5
    hue: float = 0.08
    tactile_crop: bool = True  # random crop for tactile frames too (never colour jitter)

    def __post_init__(self) -> None:
        if not 0.5 <= self.crop_ratio <= 1.0:
            raise ConfigError(f"{self.crop_ratio=} must be in [0.5, 1]")


def resize_frames(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, h, w, 3) uint8; area interpolation when shrinking (no aliasing)."""
    h, w = size
    if frames.shape[1:3] == (h, w):
        return frames
    interp = cv2.INTER_AREA if h < frames.shape[1] else cv2.INTER_LINEAR
    out = np.empty((len(frames), h, w, frames.shape[3]), dtype=frames.dtype)
    for i, f in enumerate(frames):
        out[i] = cv2.resize(f, (w, h), interpolation=interp)
    return out


def to_tensor(frames: np.ndarray) -> torch.Tensor:
    """(T, H, W, 3) uint8 -> (T, 3, H, W) float32 in [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(frames))
    return x.permute(0, 3, 1, 2).float().div_(255.0)


def _crop_resize(frames: np.ndarray, top: int, left: int, ch: int, cw: int) -> np.ndarray:
    """Crop (T, H, W, 3) uint8 to (ch, cw) at (top, left), resize back to (H, W) (cv2 on uint8:
    ~20x faster than torch's bilinear upsampling on float, which dominated a sample's cost)."""
    H, W = frames.shape[1:3]
    crop = frames[:, top : top + ch, left : left + cw]
    if (ch, cw) == (H, W):
        return crop
    return np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) for f in crop])


def crop_size(H: int, W: int, ratio: float) -> tuple[int, int]:
    return max(1, round(H * ratio)), max(1, round(W * ratio))


def center_crop_resize(frames: np.ndarray, ratio: float) -> np.ndarray:
    """Evaluation counterpart of the random crop: the central crop, resized back."""
    H, W = frames.shape[1:3]
    ch, cw = crop_size(H, W, ratio)
    return _crop_resize(frames, (H - ch) // 2, (W - cw) // 2, ch, cw)


def random_crop_resize(frames: np.ndarray, ratio: float) -> np.ndarray:
    """One random crop for all frames of (T, H, W, 3) (torch's RNG: seeded per DataLoader worker)."""
    H, W = frames.shape[1:3]
    ch, cw = crop_size(H, W, ratio)
    top = int(torch.randint(0, H - ch + 1, ()))
    left = int(torch.randint(0, W - cw + 1, ()))
    return _crop_resize(frames, top, left, ch, cw)


# RGB <-> YIQ: hue is a rotation of the (I, Q) chroma plane, so a hue shift is linear in RGB.
_RGB_TO_YIQ = torch.tensor(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], dtype=torch.float32
)
_YIQ_TO_RGB = torch.linalg.inv(_RGB_TO_YIQ)
_GREY = _RGB_TO_YIQ[0]  # luma weights


class ColorJitter:
    """Brightness, contrast, saturation and hue jitter fused into one affine colour map per call
    (shared by all frames given): ~20x faster than torchvision's HSV round trip, which made the
    augmented loader slower than the trainer. Hue rotates chroma in YIQ by 2*pi*h, h ~ U(-hue, hue)
    (torchvision shifts H in HSV; both turn the colour wheel by the same fraction)."""

    def __init__(self, brightness: float, contrast: float, saturation: float, hue: float):
        self.brightness, self.contrast, self.saturation, self.hue = (
            brightness,
            contrast,
            saturation,
            hue,
        )

    @staticmethod
    def _factor(spread: float) -> float:
        return float(torch.empty(()).uniform_(max(0.0, 1 - spread), 1 + spread))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(T, 3, H, W) float in [0, 1] -> same, one random colour map for all T frames."""
        b, c, s = (self._factor(v) for v in (self.brightness, self.contrast, self.saturation))
        theta = float(torch.empty(()).uniform_(-self.hue, self.hue)) * 2 * np.pi
        cos, sin = np.cos(theta), np.sin(theta)
        rot = torch.tensor([[1, 0, 0], [0, cos, -sin], [0, sin, cos]], dtype=torch.float32)
        sat = s * torch.eye(3) + (1 - s) * torch.outer(torch.ones(3), _GREY)  # blend with grey
        M = _YIQ_TO_RGB @ rot @ _RGB_TO_YIQ @ sat * (b * c)  # (3, 3) colour map
        mean_grey = (x.mean(dim=(0, 2, 3)) @ _GREY) * b  # contrast pivots on the mean luma
        offset = (1 - c) * mean_grey  # grey is invariant under sat and hue: offset stays grey
        y = torch.einsum("ij,tjhw->tihw", M, x) + offset
        return y.clamp_(0, 1)


class ImageTransform:
    """Frames of one key, (T, H, W, 3) uint8 at the target size -> (T, 3, H, W) float32 [0, 1]."""

    def __init__(self, key: str, aug: Augmentation):
        self.tactile = key in TACTILE_KEYS
        self.aug = aug
        self.ratio = aug.crop_ratio if (aug.tactile_crop or not self.tactile) else 1.0
        self.jitter = None
        if not self.tactile:
            self.jitter = ColorJitter(aug.brightness, aug.contrast, aug.saturation, aug.hue)

    def __call__(self, frames: np.ndarray, train: bool) -> torch.Tensor:
        if not train:
            return to_tensor(center_crop_resize(frames, self.ratio))
        x = to_tensor(random_crop_resize(frames, self.ratio))
        return self.jitter(x) if self.jitter is not None else x


def window_indices(current: int, horizon: int, stride: int = 1, first: int = 0) -> np.ndarray:
    """The `horizon` frame indices ending at `current`, `stride` apart; clamped to `first`
    (Diffusion Policy's padding: repeat the first frame before an episode starts)."""
    idx = current - stride * np.arange(horizon - 1, -1, -1)
    return np.maximum(idx, first)


def stack_observations(
    history: Sequence[Mapping[str, np.ndarray]],
    image_sizes: Mapping[str, tuple[int, int]],
    lowdim_keys: Sequence[str],
    n_obs_steps: int = 2,
    tactile_obs_steps: int | None = None,
    obs_stride: int = 1,
    crop_ratio: float = 0.95,
    tactile_crop: bool = True,
) -> dict[str, torch.Tensor]:
    """Raw per-step observations (oldest first, last = now) -> the policy's batched obs, (1, T, ...).

    Exactly the dataset's evaluation-mode pipeline: same frame selection and padding (a short
    history repeats its first step), same resize, same centre crop; images (1, T, 3, h, w) float32
    in [0, 1], low-dim (1, T, d) float32.
    """
    if not history:
        raise ObservationError("stack_observations: empty observation history")
    t_tac = tactile_obs_steps or n_obs_steps
    aug = Augmentation(crop_ratio=crop_ratio, tactile_crop=tactile_crop)
    out = {}
    for key in [*image_sizes, *lowdim_keys]:
        horizon = t_tac if key in TACTILE_KEYS else n_obs_steps
        idx = window_indices(len(history) - 1, horizon, obs_stride)
        try:
            frames = np.stack([np.asarray(history[i][key]) for i in idx])
        except KeyError:
            raise ObservationError(
                f"observation is missing {key!r} (has: {', '.join(sorted(history[-1]))})"
            ) from None
        spec = SCHEMA.get(key)
        if spec is not None:
            numeric_ok = spec.dtype.kind == "f" and frames.dtype.kind in "fiu"
            dtype = spec.dtype if numeric_ok else frames.dtype
            if not spec.matches(frames.shape[1:], dtype):
                raise ObservationError(
                    f"observation {key} is {frames.shape[1:]} {frames.dtype}, "
                    f"expected {spec.describe().replace('(N, ', '(')}"
                )
        if key in image_sizes:
            frames = resize_frames(frames, tuple(image_sizes[key]))
            out[key] = ImageTransform(key, aug)(frames, train=False)[None]
        else:
            out[key] = torch.from_numpy(frames.astype(np.float32))[None]
    return out
