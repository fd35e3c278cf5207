"""Privileged pretraining labels of the insertion task (see `gelfusion.sim.labels`).

Vision: where the peg's tip and the round target hole (its centre on the box's top surface) are
relative to the TCP, and whether the peg is held: what a policy must localise to reach the peg
and carry it over the hole. The hole's xy once more, asked only while the peg is over or beside it
(`hole_near_*`, on the scale of those frames): asked everywhere, its last centimetres weigh
nothing against the decimetres of the carry, and the encoder read no direction to it inside
10 cm; with them it reads the hole from 1-10 cm to a fifth of the distance (results/insertion/
investigation.md, section 35). Tactile, per pad: the shared pad statistics, the peg's share of
the pad's force and the peg-box force (the contact that signals a rim landing).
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

# the expert's phases with the carried peg over or beside the hole (`Expert.act`)
NEAR_PHASES = ("lower", "shift", "align", "insert", "back_off")

SPEC = LabelSpec(
    vision=(
        ("peg_tip_x", "m"),
        ("peg_tip_y", "m"),
        ("peg_tip_z", "m"),
        ("hole_x", "m"),
        ("hole_y", "m"),
        ("hole_z", "m"),
        ("held", "flag"),
        ("hole_near_x", "m"),
        ("hole_near_y", "m"),
    ),
    tactile=(*PAD_LABELS, ("peg_force", "log1p N"), ("peg_box_force", "log1p N")),
    # the hole only once the peg is carried: while the expert grasps and lifts, the gripper's own
    # wrist and palm hide it (benchmarks/hole_occlusion.py: a median 0 % of its opening seen, 88 %
    # in the carry). Measured, 300 episodes at 96 px: the hole no better where it is asked
    # (transport RMSE 128 / 141 mm, lower 31 / 23) than asked everywhere, where the approach's
    # frames, which often show the box, teach it too (results/insertion/investigation.md, section 32)
    vision_phases=tuple(
        (
            f"hole_{a}",
            ("transport", "lower", "shift", "align", "insert", "release", "back_off", "retreat"),
        )
        for a in "xyz"
    )
    + tuple((f"hole_near_{a}", NEAR_PHASES) for a in "xy"),
    phase_only=("hole_near_x", "hole_near_y"),
)


def labels(env, info: dict) -> Labels:
    """One step's labels from the env (unwrapped) and the info of that step or reset."""
    hole = np.array([*info["target_hole"], BOX_TOP])
    hole_in_tcp = in_tcp(env, hole)
    vision = [*in_tcp(env, info["peg_tip"]), *hole_in_tcp, float(info["held"]), *hole_in_tcp[:2]]
    box = float(np.log1p(info["peg_box_force"]))
    tactile = {
        s: [*pad_labels(env, info, s), float(np.log1p(env.pad_normal_force(s, ("peg",)))), box]
        for s in SIDES
    }
    return make_labels(vision, tactile, SPEC)
