"""Privileged pretraining labels of the wiping task (see `gelfusion.sim.labels`).

Vision: the board plane relative to the TCP (the felt's clearance above it along the TCP's axis and
its normal in the TCP frame: height and slope), where the felt is along the ink (from its start
and to its end, metres in the board frame) and the fraction of ink erased. The clearance stops at
0 on contact: how far the felt is pressed in is contact state, which only the tactile labels
carry, so that the wrist encoder every variant shares learns to localise the board, not to feel it. Tactile, per pad: the
shared pad statistics, how far the eraser is pushed into the grasp (it shifts the handle in the
pads) and the board's force on the felt (what the judge bands).
"""

from __future__ import annotations

import numpy as np

from gelfusion.sim.labels import PAD_LABELS, SIDES, Labels, LabelSpec, make_labels, pad_labels
from gelfusion.sim.tasks.wipe.scene import FELT_BOTTOM

SPEC = LabelSpec(
    vision=(
        ("board_clearance", "m"),
        ("board_normal_x", "unit"),
        ("board_normal_y", "unit"),
        ("board_normal_z", "unit"),
        ("from_ink_start", "m"),
        ("to_ink_end", "m"),
        ("erased", "fraction"),
    ),
    tactile=(*PAD_LABELS, ("eraser_slide", "mm"), ("board_force", "log1p N")),
)


def labels(env, info: dict) -> Labels:
    """One step's labels from the env (unwrapped) and the info of that step or reset."""
    pos, R = env.tcp_pose()
    normal = env.board_R[:, 2]  # the board surface's upward normal (world)
    axis = R[:, 2]  # the TCP's +z, towards the fingertips
    # the felt's bottom face, then along the TCP axis to the board plane (0 once pressed in)
    felt = pos + axis * FELT_BOTTOM
    denom = float(axis @ -normal)
    gap = max(0.0, float((felt - env.board_pos) @ normal) / max(denom, 1e-3))
    x = float(env.eraser_board_xy()[0])
    vision = [
        gap,
        *(R.T @ normal),
        x - env.ink_start_x,
        env.ink_end_x - x,
        float(info["progress"]),
    ]
    tactile = {
        s: [
            *pad_labels(env, info, s),
            1000.0 * float(info["eraser_slide"]),
            float(np.log1p(info["board_force"])),
        ]
        for s in SIDES
    }
    return make_labels(vision, tactile, SPEC)
