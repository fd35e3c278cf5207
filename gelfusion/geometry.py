"""Rotations and poses: axis-angle <-> matrix <-> 6D, 10D pose actions, UMI-style relative poses.

The 6D rotation is the first two *rows* of the rotation matrix (as UMI stores it); the way back
is Gram-Schmidt. Every function is batched over leading axes and works on numpy arrays and torch
tensors alike (torch in, torch out), so the dataset, the policy and the robot runner share it.
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


def _lib(x: Array):
    return torch if isinstance(x, torch.Tensor) else np


def _norm(x: Array, keepdim: bool = True) -> Array:
    if isinstance(x, torch.Tensor):
        return torch.linalg.norm(x, dim=-1, keepdim=keepdim)
    return np.linalg.norm(x, axis=-1, keepdims=keepdim)


def _cross(a: Array, b: Array) -> Array:
    if isinstance(a, torch.Tensor):
        return torch.linalg.cross(a, b, dim=-1)
    return np.cross(a, b)


def _stack(xs: list, axis: int) -> Array:
    if isinstance(xs[0], torch.Tensor):
        return torch.stack(xs, dim=axis)
    return np.stack(xs, axis=axis)


def _cat(xs: list, axis: int = -1) -> Array:
    if isinstance(xs[0], torch.Tensor):
        return torch.cat(xs, dim=axis)
    return np.concatenate(xs, axis=axis)


def axis_angle_to_matrix(rotvec: Array) -> Array:
    """Rodrigues' formula: (..., 3) rotation vector -> (..., 3, 3) matrix."""
    lib = _lib(rotvec)
    theta = _norm(rotvec)  # (..., 1)
    small = theta < 1e-8
    safe = lib.where(small, lib.ones_like(theta), theta)
    k = rotvec / safe
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = lib.zeros_like(kx)
    K = _stack(
        [_stack([zero, -kz, ky], -1), _stack([kz, zero, -kx], -1), _stack([-ky, kx, zero], -1)], -2
    )
    th = theta[..., None]  # (..., 1, 1)
    eye = lib.eye(3, dtype=rotvec.dtype)
    if isinstance(rotvec, torch.Tensor):
        eye = eye.to(rotvec.device)
    R = eye + lib.sin(th) * K + (1 - lib.cos(th)) * (K @ K)
    # For tiny angles, first order: I + [r]x (exact to O(theta^2)).
    rx, ry, rz = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    R_small = eye + _stack(
        [_stack([zero, -rz, ry], -1), _stack([rz, zero, -rx], -1), _stack([-ry, rx, zero], -1)], -2
    )
    return lib.where(small[..., None], R_small, R)


def matrix_to_axis_angle(R: Array) -> Array:
    """(..., 3, 3) rotation matrix -> (..., 3) rotation vector with angle in [0, pi]."""
    lib = _lib(R)
    trace = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    theta = lib.arccos(lib.clip((trace - 1) / 2, -1.0, 1.0))
    # w = 2 sin(theta) k: the skew-symmetric part of R.
    w = _stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin = lib.sin(theta)
    safe_sin = lib.where(lib.abs(sin) > 1e-6, sin, lib.ones_like(sin))
    generic = w * (theta / (2 * safe_sin))[..., None]
    near_zero = w / 2  # R ~ I + [r]x
    # Near pi, sin -> 0 and w loses precision: (R + R^T)/2 + (1 - cos) ... use k k^T = (R + I) / 2
    # (exact at pi), taking the column of the largest diagonal entry; the sign follows w.
    B = (R + R.swapaxes(-1, -2) if isinstance(R, np.ndarray) else R + R.transpose(-1, -2)) / 2
    diag = _stack([B[..., 0, 0], B[..., 1, 1], B[..., 2, 2]], -1)
    j = diag.argmax(-1) if isinstance(diag, torch.Tensor) else np.argmax(diag, axis=-1)
    cos = lib.cos(theta)[..., None, None]
    kkT = (
        B
        - cos
        * (
            lib.eye(3, dtype=R.dtype)
            if isinstance(R, np.ndarray)
            else torch.eye(3, dtype=R.dtype, device=R.device)
        )
    ) / lib_clamp(1 - cos)
    if isinstance(R, torch.Tensor):
        col = torch.gather(kkT, -1, j[..., None, None].expand(*j.shape, 3, 1))[..., 0]
    else:
        col = np.take_along_axis(kkT, j[..., None, None].repeat(3, axis=-2), axis=-1)[..., 0]
    k = col / lib_clamp(_norm(col))
    sign = lib.where((k * w).sum(-1) < 0, -lib.ones_like(theta), lib.ones_like(theta))
    near_pi = k * (sign * theta)[..., None]
    out = lib.where((theta < 1e-4)[..., None], near_zero, generic)
    return lib.where((theta > np.pi - 1e-2)[..., None], near_pi, out)


def matrix_to_rot6d(R: Array) -> Array:
    """(..., 3, 3) -> (..., 6): the first two rows, flattened (UMI's convention)."""
    return R[..., :2, :].reshape(*R.shape[:-2], 6)


def rot6d_to_matrix(d6: Array) -> Array:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows; robust to non-orthonormal input."""
    a1, a2 = d6[..., :3], d6[..., 3:6]
    b1 = a1 / lib_clamp(_norm(a1))
    b2 = (
        a2 - (b1 * a2).sum(-1, keepdims=True) * b1
        if isinstance(d6, np.ndarray)
        else a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    )
    b2 = b2 / lib_clamp(_norm(b2))
    b3 = _cross(b1, b2)
    return _stack([b1, b2, b3], -2)


def lib_clamp(n: Array, eps: float = 1e-8) -> Array:
    if isinstance(n, torch.Tensor):
        return n.clamp_min(eps)
    return np.maximum(n, eps)


def axis_angle_to_rot6d(rotvec: Array) -> Array:
    return matrix_to_rot6d(axis_angle_to_matrix(rotvec))


def rot6d_to_axis_angle(d6: Array) -> Array:
    return matrix_to_axis_angle(rot6d_to_matrix(d6))


def pose_to_matrix(pos: Array, rotvec: Array) -> Array:
    """(..., 3) position + (..., 3) rotation vector -> (..., 4, 4) homogeneous transform."""
    lib = _lib(pos)
    R = axis_angle_to_matrix(rotvec)
    top = _cat([R, pos[..., :, None]], -1)  # (..., 3, 4)
    bottom = lib.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return _cat([top, bottom], -2)


def matrix_to_pose10(T: Array, gripper: Array) -> Array:
    """(..., 4, 4) transform + (..., 1) gripper width -> (..., 10) [pos, rot6d, gripper]."""
    return _cat([T[..., :3, 3], matrix_to_rot6d(T[..., :3, :3]), gripper], -1)


def pose10_to_matrix(pose10: Array) -> tuple[Array, Array]:
    """(..., 10) -> ((..., 4, 4) transform, (..., 1) gripper width)."""
    lib = _lib(pose10)
    R = rot6d_to_matrix(pose10[..., 3:9])
    top = _cat([R, pose10[..., :3, None]], -1)
    bottom = lib.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return _cat([top, bottom], -2), pose10[..., 9:10]


def invert_transform(T: Array) -> Array:
    """Inverse of a rigid (..., 4, 4) transform without a general matrix inverse."""
    lib = _lib(T)
    R = T[..., :3, :3]
    Rt = R.swapaxes(-1, -2) if isinstance(T, np.ndarray) else R.transpose(-1, -2)
    t = -(Rt @ T[..., :3, 3:4])
    top = _cat([Rt, t], -1)
    bottom = lib.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return _cat([top, bottom], -2)


def relative_transform(T: Array, T_ref: Array) -> Array:
    """UMI's `relative`: express T in the frame of T_ref, i.e. inv(T_ref) @ T (T_ref -> identity)."""
    return invert_transform(T_ref) @ T


def absolute_transform(T_rel: Array, T_ref: Array) -> Array:
    """Inverse of `relative_transform`: T_ref @ T_rel."""
    return T_ref @ T_rel
