"""The one observation/action schema that flows through store, dataset, policy, sim and robot.

Key names follow the GelFusion authors' released data (which follows UMI).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CAMERA = "camera0_rgb"
GEL_LEFT = "gel_left_rgb"
GEL_RIGHT = "gel_right_rgb"
EEF_POS = "robot0_eef_pos"
EEF_ROT = "robot0_eef_rot_axis_angle"
GRIPPER = "robot0_gripper_width"
DEMO_START_POSE = "robot0_demo_start_pose"
DEMO_END_POSE = "robot0_demo_end_pose"
DIFF_INTENSITY = "diff_indensity"  # sic: the authors' spelling of their precomputed F_dyn
TIMESTAMP = "timestamp"
ACTION = "action"

IMAGE_KEYS = (CAMERA, GEL_LEFT, GEL_RIGHT)
TACTILE_KEYS = (GEL_LEFT, GEL_RIGHT)
PROPRIO_KEYS = (EEF_POS, EEF_ROT, GRIPPER)

ACTION_DIM = 10  # position 3 + 6D rotation + gripper width 1
ACTION_HORIZON = 16
POSE10_SLICES = {"pos": slice(0, 3), "rot6d": slice(3, 9), "gripper": slice(9, 10)}


@dataclass(frozen=True)
class KeySpec:
    """Shape (per frame, without the leading frame axis) and dtype of one stored stream."""

    shape: tuple[int, ...]  # -1 marks a free dimension (image height/width)
    dtype: np.dtype

    def matches(self, shape: tuple[int, ...], dtype: np.dtype) -> bool:
        if np.dtype(dtype) != np.dtype(self.dtype) or len(shape) != len(self.shape):
            return False
        return all(s == -1 or s == a for s, a in zip(self.shape, shape))

    def describe(self) -> str:
        dims = ", ".join("*" if s == -1 else str(s) for s in self.shape)
        return f"(N, {dims}) {np.dtype(self.dtype).name}"


SCHEMA: dict[str, KeySpec] = {
    CAMERA: KeySpec((-1, -1, 3), np.dtype(np.uint8)),
    GEL_LEFT: KeySpec((-1, -1, 3), np.dtype(np.uint8)),
    GEL_RIGHT: KeySpec((-1, -1, 3), np.dtype(np.uint8)),
    EEF_POS: KeySpec((3,), np.dtype(np.float32)),
    EEF_ROT: KeySpec((3,), np.dtype(np.float32)),
    GRIPPER: KeySpec((1,), np.dtype(np.float32)),
    DEMO_START_POSE: KeySpec((6,), np.dtype(np.float32)),
    DEMO_END_POSE: KeySpec((6,), np.dtype(np.float32)),
    DIFF_INTENSITY: KeySpec((2,), np.dtype(np.float32)),
    TIMESTAMP: KeySpec((), np.dtype(np.float64)),
    ACTION: KeySpec((ACTION_DIM,), np.dtype(np.float32)),
}
