"""Privileged pretraining labels of the chip-picking task (see `gelfusion.sim.labels`).

Vision: the chip's and the plate's centres relative to the TCP, the chip's length (what sets the
grasp width; it is visible) and whether it is broken (it darkens). Tactile, per pad: the shared
pad statistics and the chip's force on that pad (what decides breaking and the grip's success).
"""

from __future__ import annotations

import numpy as np

from gelfusion.sim.labels import (
    PAD_LABELS,
    SIDES,
    Labels,
    LabelSpec,
    in_tcp,
    make_labels,
    pad_labels,
)
from gelfusion.sim.tasks.chip_pick.scene import PLATE_TOP, PLATE_XY

SPEC = LabelSpec(
    vision=(
        ("chip_x", "m"),
        ("chip_y", "m"),
        ("chip_z", "m"),
        ("plate_x", "m"),
        ("plate_y", "m"),
        ("plate_z", "m"),
        ("chip_length", "m"),
        ("broken", "flag"),
    ),
    tactile=(*PAD_LABELS, ("chip_force", "log1p N")),
)


def labels(env, info: dict) -> Labels:
    """One step's labels from the env (unwrapped) and the info of that step or reset."""
    plate = np.array([*PLATE_XY, PLATE_TOP])
    vision = [
        *in_tcp(env, info["chip_pos"]),
        *in_tcp(env, plate),
        float(env.scenario.length),
        float(env.chip_broken),
    ]
    tactile = {
        s: [*pad_labels(env, info, s), float(np.log1p(info[f"chip_force_{s}"]))] for s in SIDES
    }
    return make_labels(vision, tactile, SPEC)
