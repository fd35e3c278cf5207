"""The fixed (parameter-free) part of GelFusion's dual-channel tactile representation.

Shared by the policy (dynamic features F_dyn), the simulated GelSight and the real sensor path:
grey-level differences between consecutive frames binarized at a threshold (Fig. 2c), their
spatial mean and variance (Fig. 2d), and the background residual used as a force proxy and
contact mask (the chip task's relative force, Appendix C.3) and, summarised as area and centroid,
as the contact channel F_con (where a grasped object sits along the pads).

Images are torch tensors (..., 3, H, W) float in [0, 1] or numpy arrays (..., H, W, 3) uint8 /
float in [0, 1]; outputs follow the input's library.
"""

from __future__ import annotations

import numpy as np
import torch

# Default binarization threshold on grey-level differences, in [0, 1] intensity units (15/255).
# Why: a webcam GelSight's per-pixel noise is ~2 grey levels (std), so the difference of two
# frames has std ~3 levels; 15 levels is ~5 sigma above it (noise almost never fires) while gel
# deformation under contact changes the shading by 20-100 levels. See tests on the real frames.
DEFAULT_DIFF_THRESHOLD = 15.0 / 255.0
# Background residuals: a pixel is "in contact" when it departs from the no-contact frame by more
# than this (max over colour channels). Measured on the real frames (tests/test_tactile.py):
# away from the contact (beyond twice its radius) 99% of residuals stay below 12-18 levels, and
# 15 levels flags up to 3.0% of those pixels, 20 levels at most 0.5%; inside the contact the median
# residual is 32-41 levels. 20 keeps the no-contact force proxy near 0 without losing contacts.
DEFAULT_RESIDUAL_THRESHOLD = 20.0 / 255.0
# Contact mask: the residual is high-passed first (a Gaussian of this fraction of the image
# width is subtracted), which removes the slow illumination drift between the background and the
# frame and the comet-shaped shading halo beside a press, then thresholded.
DEFAULT_CONTACT_THRESHOLD = 20.0 / 255.0
CONTACT_HIGHPASS = 0.1

_LUMA = (0.299, 0.587, 0.114)  # ITU-R BT.601


def grey(images):
    """Grey level in [0, 1]: torch (..., 3, H, W) -> (..., H, W); numpy (..., H, W, 3) -> (..., H, W)."""
    if isinstance(images, torch.Tensor):
        w = torch.tensor(_LUMA, dtype=torch.float32, device=images.device)
        return torch.einsum("...chw,c->...hw", images.float(), w)
    x = np.asarray(images)
    scale = 1.0 / 255.0 if x.dtype == np.uint8 else 1.0
    return (x.astype(np.float32) @ np.asarray(_LUMA, dtype=np.float32)) * scale


def binarized_difference(prev, curr, threshold: float = DEFAULT_DIFF_THRESHOLD):
    """|grey(curr) - grey(prev)| > threshold as 0/1 float: where the gel changed between frames."""
    diff = grey(curr) - grey(prev)
    if isinstance(diff, torch.Tensor):
        return (diff.abs() > threshold).float()
    return (np.abs(diff) > threshold).astype(np.float32)


def binary_stats(mask):
    """Spatial mean and variance of a 0/1 map (..., H, W) -> (..., 2)."""
    if isinstance(mask, torch.Tensor):
        flat = mask.flatten(-2)
        return torch.stack([flat.mean(-1), flat.var(-1, unbiased=False)], dim=-1)
    flat = mask.reshape(*mask.shape[:-2], -1)
    return np.stack([flat.mean(-1), flat.var(-1)], axis=-1).astype(np.float32)


def dynamic_features(frames, threshold: float = DEFAULT_DIFF_THRESHOLD):
    """F_dyn for a frame sequence: per consecutive pair, (mean, variance) of the binarized difference.

    torch (..., T, 3, H, W) or numpy (..., T, H, W, 3) -> (..., T-1, 2). Identical frames give 0.
    The variance of a 0/1 map is m(1 - m) for mean m; it is kept as the paper defines F_dyn.
    """
    if isinstance(frames, torch.Tensor):
        prev, curr = frames[..., :-1, :, :, :], frames[..., 1:, :, :, :]
    else:
        prev, curr = frames[..., :-1, :, :, :], frames[..., 1:, :, :, :]
    return binary_stats(binarized_difference(prev, curr, threshold))


def residual(frame, background):
    """Max over colour channels of |frame - background|, in [0, 1]: (..., H, W)."""
    if isinstance(frame, torch.Tensor):
        return (frame.float() - background.float()).abs().amax(dim=-3)
    f = np.asarray(frame, dtype=np.float32)
    b = np.asarray(background, dtype=np.float32)
    scale = 1.0 / 255.0 if np.asarray(frame).dtype == np.uint8 else 1.0
    return np.abs(f - b).max(axis=-1) * scale


def binarized_residual(frame, background, threshold: float = DEFAULT_RESIDUAL_THRESHOLD):
    """Background-subtracted contact map as 0/1 float: (..., H, W)."""
    r = residual(frame, background)
    if isinstance(r, torch.Tensor):
        return (r > threshold).float()
    return (r > threshold).astype(np.float32)


def force_proxy(frame, background, threshold: float = DEFAULT_RESIDUAL_THRESHOLD):
    """Relative grasp force as the paper measures it: mean of the binarized background residual."""
    m = binarized_residual(frame, background, threshold)
    if isinstance(m, torch.Tensor):
        return m.flatten(-2).mean(-1)
    return m.reshape(*m.shape[:-2], -1).mean(-1)


def contact_geometry(frames, background, threshold: float = DEFAULT_RESIDUAL_THRESHOLD):
    """Where the gel is pressed, as numbers: (area, u, v) per frame, the F_con of a GelSight.

    torch (..., 3, H, W) or numpy (..., H, W, 3), with a background of the same image shape.
    `area` is the fraction of pixels whose residual exceeds `threshold`, (u, v) their mean
    position in [-1, 1] (u along the image width, v down its height; 0 when nothing is pressed).
    On a parallel gripper u reads where a grasped object sits along the pad: the in-hand offset
    that the wrist camera cannot see once the fingers close. -> (..., 3)
    """
    m = binarized_residual(frames, background, threshold)  # (..., H, W)
    h, w = m.shape[-2:]
    if isinstance(m, torch.Tensor):
        us = torch.linspace(-1.0, 1.0, w, device=m.device) if w > 1 else m.new_zeros(1)
        vs = torch.linspace(-1.0, 1.0, h, device=m.device) if h > 1 else m.new_zeros(1)
        total = m.sum((-2, -1))
        u = (m.sum(-2) * us).sum(-1) / total.clamp_min(1.0)
        v = (m.sum(-1) * vs).sum(-1) / total.clamp_min(1.0)
        return torch.stack([total / (h * w), u, v], dim=-1)
    us = np.linspace(-1.0, 1.0, w) if w > 1 else np.zeros(1)
    vs = np.linspace(-1.0, 1.0, h) if h > 1 else np.zeros(1)
    total = m.sum((-2, -1))
    u = (m.sum(-2) * us).sum(-1) / np.maximum(total, 1.0)
    v = (m.sum(-1) * vs).sum(-1) / np.maximum(total, 1.0)
    return np.stack([total / (h * w), u, v], axis=-1).astype(np.float32)


def _to_float_hwc(x) -> np.ndarray:
    """numpy (H, W, 3) float32 in [0, 1] from uint8/float numpy or a torch (3, H, W) tensor."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().float().permute(1, 2, 0).numpy()
    x = np.asarray(x)
    return x.astype(np.float32) / 255.0 if x.dtype == np.uint8 else x.astype(np.float32)


def _lowpass(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of (H, W, C) float; wide kernels run on a downsampled copy (same result)."""
    import cv2

    k = max(1, int(sigma // 4))
    if k == 1:
        return cv2.GaussianBlur(x, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    h, w = x.shape[:2]
    small = cv2.resize(x, (max(1, w // k), max(1, h // k)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / k, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def contact_mask(
    frame,
    background,
    threshold: float = DEFAULT_CONTACT_THRESHOLD,
    highpass: float = CONTACT_HIGHPASS,
    smooth: float = 0.005,
) -> np.ndarray:
    """Where the gel is touched in one frame: bool (H, W), the largest blob with its holes filled.

    The signed difference to the background is high-passed (minus a Gaussian of `highpass` x width)
    so slow lighting drift does not count, smoothed (`smooth` x width), maxed over channels and
    thresholded; the largest connected blob is kept and filled (the flat centre of a pressed ball
    looks like the background but is in contact). Empty when nothing passes the threshold. Meant for
    local contacts: a flat press covering the whole pad is the force proxy's job, not the mask's.
    """
    import cv2

    f, b = _to_float_hwc(frame), _to_float_hwc(background)
    w = f.shape[1]
    d = f - b
    if highpass > 0:
        d = d - _lowpass(d, highpass * w)
    r = np.abs(d).max(-1)
    if smooth > 0:
        r = cv2.GaussianBlur(r, (0, 0), max(smooth * w, 0.5))
    m = (r > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(m.shape, dtype=bool)
    blob = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    # Fill holes: background components of the complement that do not touch the border.
    n2, outside = cv2.connectedComponents(1 - blob, connectivity=4)
    border = np.unique(np.concatenate([outside[0], outside[-1], outside[:, 0], outside[:, -1]]))
    holes = ~np.isin(outside, border)
    return blob.astype(bool) | holes


def contact_centroid(mask) -> tuple[float, float] | None:
    """(x, y) pixel centre of a contact mask, or None if empty.

    The centre of the blob's core (points deeper than 60% of the deepest, by distance transform),
    which ignores thin tails and halos that a plain centroid would follow.
    """
    import cv2

    m = np.asarray(mask).astype(np.uint8)
    if not m.any():
        return None
    dist = cv2.distanceTransform(np.pad(m, 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    ys, xs = np.nonzero(dist >= 0.6 * dist.max())
    return float(xs.mean()), float(ys.mean())


def contact_area(mask) -> float:
    """Fraction of the image covered by a contact mask."""
    return float(np.asarray(mask, dtype=bool).mean())
