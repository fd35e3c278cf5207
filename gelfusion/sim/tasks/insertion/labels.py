"""Privileged pretraining labels of the insertion task (see `gelfusion.sim.labels`).

Vision: where the peg's tip and the round target hole (its centre on the box's top surface) are
relative to the TCP, and whether the peg is held: what a policy must localise to reach the peg
and carry it over the hole. The `near` labels are the same xy offsets companded by
NEAR * tanh(v / NEAR): standardised over a whole episode, a raw offset's variance is the
decimetres of the approach, and an encoder trained on it leaves the last millimetres before the
grasp unresolved (a linear probe of such features is no better than the offsets' spread within
2 cm of the peg); the companded label spends its variance there. Tactile, per pad: the shared pad statistics, the peg's share of the
pad's force and the peg-box force (the contact that signals a rim landing).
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
from gelfusion.sim.tasks.insertion.scene import BOX_TOP

NEAR = 0.02  # m: offsets well inside this keep their size in the near labels, farther ones saturate


def near(v: np.ndarray) -> list[float]:
    """NEAR * tanh(v / NEAR): about v within a centimetre, +-NEAR beyond a few."""
    return [float(x) for x in NEAR * np.tanh(np.asarray(v) / NEAR)]


SPEC = LabelSpec(
    vision=(
        ("peg_tip_x", "m"),
        ("peg_tip_y", "m"),
        ("peg_tip_z", "m"),
        ("hole_x", "m"),
        ("hole_y", "m"),
        ("hole_z", "m"),
        ("held", "flag"),
        ("peg_tip_near_x", "m"),
        ("peg_tip_near_y", "m"),
        ("hole_near_x", "m"),
        ("hole_near_y", "m"),
    ),
    tactile=(*PAD_LABELS, ("peg_force", "log1p N"), ("peg_box_force", "log1p N")),
)


def labels(env, info: dict) -> Labels:
    """One step's labels from the env (unwrapped) and the info of that step or reset."""
    hole = np.array([*info["target_hole"], BOX_TOP])
    peg, target = in_tcp(env, info["peg_tip"]), in_tcp(env, hole)
    vision = [*peg, *target, float(info["held"]), *near(peg[:2]), *near(target[:2])]
    box = float(np.log1p(info["peg_box_force"]))
    tactile = {
        s: [*pad_labels(env, info, s), float(np.log1p(env.pad_normal_force(s, ("peg",)))), box]
        for s in SIDES
    }
    return make_labels(vision, tactile, SPEC)
