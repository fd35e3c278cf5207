"""The wiping scene: a whiteboard with a pool of ink segments, and the eraser held by the gripper.

Eraser (TCP frame: +z from the wrist towards the fingertips, fingers along +-y): a tapered handle
between the pads on a sprung slide along the TCP z axis (the gel's shear plus the grip's give),
and a felt block whose contact face is split into sub-pads (local pressure). Poses and sizes are
kept at the 10 um precision the scene has always had, so the compiled model does not change.
"""

from __future__ import annotations

import mujoco
import numpy as np

from gelfusion.sim.tasks.wipe.scenarios import BOARD_SIZE, INK_WIDTH

ERASER_STIFFNESS = 3000.0  # N/m of the spring between grasp and eraser (gel shear + grip give)
ERASER_DAMPING = 25.0  # N s/m, about critical for the eraser's mass
ERASER_MASS = 0.06
HANDLE_TOP = -0.007  # m: the handle's upper edge at rest, 5 mm inside the pads' view (+-12 mm)
HANDLE_BOTTOM = 0.020
HANDLE_HALF_WIDTH = 0.011  # m, half thickness of the handle at its top edge (between the pads)
HANDLE_TAPER = 0.06  # m/m: each side of the handle thickens by 0.6 mm per cm downwards
FELT_HALF = (0.025, 0.06)  # m: the felt is 5 cm along the pass by 12 cm across it
FELT_TOP, FELT_BOTTOM = 0.020, 0.040  # m, TCP z of the felt block's faces
SUBPADS = (2, 4)  # the felt's contact face is split into 2 x 4 sub-pads (local pressure)
# The felt-board contact is frictionless (condim 1): with MuJoCo's soft contacts, felt friction
# made the pressing force chatter in a 60-80 ms sawtooth (+-2 N) that no real eraser shows.
GRIP_WIDTH = 2 * HANDLE_HALF_WIDTH - 0.004  # width command: ~3 N on each pad (measured)
INK_POOL = 192  # visual ink segments pre-allocated in the model
BOX = mujoco.mjtGeom.mjGEOM_BOX
MATERIALS = {
    "whiteboard": dict(rgba=[0.93, 0.93, 0.92, 1], specular=0.3, shininess=0.6),
    "frame": dict(rgba=[0.62, 0.63, 0.66, 1]),
    "ink": dict(rgba=[0.08, 0.12, 0.45, 1]),
    "felt": dict(rgba=[0.35, 0.35, 0.37, 1]),
    "handle": dict(rgba=[0.15, 0.35, 0.75, 1]),
}
VISUAL = dict(contype=0, conaffinity=0, group=1)  # seen by the wrist camera, collides with nothing
# The pads hold the handle through soft frictionless pairs (the eraser's give is its slide joint).
PAD_HANDLE = dict(condim=1, solref=[0.015, 1], solimp=[0.05, 0.95, 0.004, 0.5, 2])


def _um10(*values: float) -> list[float]:
    """Values rounded to 10 um (5 decimals in metres)."""
    return [round(float(v), 5) for v in values]


def _add_eraser(gripper: mujoco.MjsBody) -> None:
    """The eraser as a child of the gripper body."""
    eraser = gripper.add_body(name="eraser", pos=[0, 0, 0], gravcomp=1)
    eraser.add_joint(
        name="eraser_slide",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 0, 1],
        stiffness=[ERASER_STIFFNESS, 0, 0],
        damping=[ERASER_DAMPING, 0, 0],
        range=[-0.008, 0.002],
    )
    eraser.explicitinertial = True
    eraser.ipos, eraser.mass, eraser.inertia = [0, 0, 0.025], ERASER_MASS, [5e-5] * 3
    half_h = 0.5 * (HANDLE_BOTTOM - HANDLE_TOP)
    zc = 0.5 * (HANDLE_BOTTOM + HANDLE_TOP)
    tilt = np.arctan(HANDLE_TAPER)
    for side, name in ((1.0, "left"), (-1.0, "right")):  # +1 faces the left pad (+y)
        yc = side * (HANDLE_HALF_WIDTH + HANDLE_TAPER * half_h - 0.002)
        plate = eraser.add_geom(
            name=f"handle_{name}",
            type=BOX,
            size=[0.02, 0.002, *_um10(half_h)],
            pos=[0, *_um10(yc, zc)],
            contype=0,
            conaffinity=0,
            material="handle",
            mass=0.01,
        )
        plate.alt.type = mujoco.mjtOrientation.mjORIENTATION_EULER
        plate.alt.euler = [*_um10(-side * tilt), 0, 0]
    eraser.add_geom(
        name="handle_core",
        type=BOX,
        size=[0.019, *_um10(HANDLE_HALF_WIDTH - 0.003, half_h)],
        pos=[0, 0, *_um10(zc)],
        material="handle",
        mass=0.001,
        **VISUAL,
    )
    block_h = 0.5 * (FELT_BOTTOM - 0.004 - FELT_TOP)
    eraser.add_geom(
        name="felt_block",
        type=BOX,
        size=[*FELT_HALF, *_um10(block_h)],
        pos=[0, 0, *_um10(FELT_TOP + block_h)],
        contype=0,
        conaffinity=0,
        material="handle",
        mass=0.001,
    )
    nx, ny = SUBPADS
    hx, hy = FELT_HALF[0] / nx, FELT_HALF[1] / ny
    for i in range(nx):
        for j in range(ny):
            x = -FELT_HALF[0] + (2 * i + 1) * hx
            y = -FELT_HALF[1] + (2 * j + 1) * hy
            eraser.add_geom(
                name=f"felt_{i}_{j}",
                type=BOX,
                size=[*_um10(hx, hy), 0.002],
                pos=_um10(x, y, FELT_BOTTOM - 0.002),
                material="felt",
                mass=0.001,
                condim=1,
                solref=[0.015, 1],
                solimp=[0.9, 0.95, 0.001, 0.5, 2],
            )


def _add_board(world: mujoco.MjsBody) -> None:
    """The whiteboard (a plane on a frame and a stand) with the hidden pool of ink segments."""
    w, h = BOARD_SIZE[0] / 2, BOARD_SIZE[1] / 2
    board = world.add_body(name="board", pos=[0, 0, 0.05])
    board.add_geom(
        name="board",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[w, h, 0.01],
        material="whiteboard",
        condim=1,
    )
    board.add_geom(
        name="board_frame",
        type=BOX,
        size=[w + 0.012, h + 0.012, 0.006],
        pos=[0, 0, -0.0075],
        material="frame",
        **VISUAL,
    )
    board.add_geom(
        name="board_stand",
        type=BOX,
        size=[w - 0.03, h - 0.03, 0.1],
        pos=[0, 0, -0.11],
        material="frame",
        **VISUAL,
    )
    for k in range(INK_POOL):
        board.add_geom(
            name=f"ink_{k}",
            type=BOX,
            size=[0.005, INK_WIDTH / 2, 0.0001],
            pos=[0, 0, -0.5],
            material="ink",
            **VISUAL,
        )


def build(spec: mujoco.MjSpec) -> None:
    """Add the board, the eraser (in the grasp, next to the fingers) and their contacts."""
    for name, attrs in MATERIALS.items():
        spec.add_material(name=name, **attrs)
    _add_board(spec.worldbody)
    _add_eraser(spec.body("gripper"))
    for side in ("left", "right"):
        spec.add_pair(geomname1=f"{side}_gel", geomname2=f"handle_{side}", **PAD_HANDLE)
    for side in ("left", "right"):
        spec.add_exclude(bodyname1=f"{side}_finger", bodyname2="eraser")
