"""The chip-picking scene: the saddle-shaped chip on a slim holder, and the plate it goes to.

The chip is two rigid halves on a sprung slide joint (its compliance). Each end is a convex rim
of constant shape (a mesh, radius CAP_RADIUS) whose gel contact is a linear spring (GEL_SOLREF),
so the contact patch grows with force the same way for every chip. Facets (visual only) draw
the saddle for the wrist camera. The largest chip is compiled; each reset resizes it in place.
Values are kept at the precision the scene has always had, so the compiled model does not change.
"""

from __future__ import annotations

import mujoco
import numpy as np

from gelfusion.sim.tasks.chip_pick.scenarios import LENGTH_RANGE, SADDLE_RANGE, WIDTH_RATIO_RANGE

CHIP_MASS = 0.004  # kg, the two halves together
CHIP_THICKNESS = 0.0015
# --- contact and breaking ---
CAP_RADIUS = 0.045  # in-plane radius of each end rim; > L/2 keeps the squeezed chip from yawing out
CAP_HALF_CHORD = 0.011
CAP_HALF_HEIGHT = 0.002
# |y| and z of the caps' apexes in the MJCF: the largest chip. Caps are moved inwards per chip at
# reset; they must stay inside the body's compiled bounding volume, or the midphase drops contacts.
CAP_NOMINAL = (LENGTH_RANGE[1] / 2, SADDLE_RANGE[1])
# Gel-chip contact (the caps have priority over the pad): direct stiffness and damping, so the
# indentation per newton does not depend on the chip's 4 g mass as a time-constant solref would;
# the damping keeps the chip from tipping on its holder when the pads first touch it.
GEL_SOLREF = (-7000.0, -100.0)
GEL_SOLIMP = (0.95, 0.95, 0.001, 0.5, 2.0)
GEL_STIFFNESS = 1450.0  # N/m: normal force per metre of indentation GEL_SOLREF gives (measured)
# --- scene layout (world, z up, table at z = 0) ---
STAND_TOP = 0.030  # the chip rests on a slim holder so the fingertips reach under its ends
STAND_RADIUS = 0.010
CHIP_XY = np.array([0.0, 0.0])
PLATE_XY = np.array([0.16, 0.0])
PLATE_RADIUS = 0.065
PLATE_TOP = 0.006
APPROACH_HEIGHT = 0.07  # the TCP starts this far above the chip's ends
# --- facets that draw the saddle for the wrist camera (visual group 1; the gel sensor ignores them)
FACETS_U, FACETS_V = 8, 6
CHIP_RGBA = (0.93, 0.76, 0.36, 1.0)
BROKEN_RGBA = (0.45, 0.30, 0.12, 1.0)
CHIP_BODIES = ("chip", "chip_b")


def cap_vertices(sign: int) -> list[float]:
    """A convex rim piece (mesh vertices, chip frame at its apex) bulging towards `sign` * y."""
    amax = np.arcsin(CAP_HALF_CHORD / CAP_RADIUS)
    pts = [
        (CAP_RADIUS * np.sin(a), sign * (CAP_RADIUS * np.cos(a) - CAP_RADIUS))
        for a in np.linspace(-amax, amax, 12)
    ]
    back = sign * (CAP_RADIUS * np.cos(amax) - CAP_RADIUS - 0.002)
    pts += [(CAP_HALF_CHORD, back), (-CAP_HALF_CHORD, back)]
    verts = [(x, y, z) for x, y in pts for z in (-CAP_HALF_HEIGHT, CAP_HALF_HEIGHT)]
    return [round(float(c), 6) for v in verts for c in v]


def facet_cells() -> list[tuple[float, float, float, float]]:
    """Cells (u, v, du, dv) of the unit disc in saddle coordinates (u along the grasp axis)."""
    cells = []
    du, dv = 2.0 / FACETS_U, 2.0 / FACETS_V
    for i in range(FACETS_U):
        for j in range(FACETS_V):
            u, v = -1 + du * (i + 0.5), -1 + dv * (j + 0.5)
            if u * u + v * v <= 1.0:
                cells.append((u, v, du, dv))
    return cells


CELLS = facet_cells()


def quat_z_to(n: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) rotating +z onto the unit vector n."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s, c = np.linalg.norm(axis), float(z @ n)
    if s < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    half = 0.5 * np.arctan2(s, c)
    return np.concatenate([[np.cos(half)], np.sin(half) * axis / s])


CYLINDER, BOX = mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX
# The caps' contact with the gel (they have priority over the pad's own soft contact).
CAP_CONTACT = dict(
    priority=3, condim=4, friction=[1.2, 0.01, 0.001], solref=[*GEL_SOLREF], solimp=[*GEL_SOLIMP]
)


def _add_plate(world: mujoco.MjsBody) -> None:
    """The chip's holder, the plate and the plate's rim (16 boxes)."""
    for name, radius, half_height, xy, rgba, friction in (
        ("chip_stand", STAND_RADIUS, STAND_TOP / 2, CHIP_XY, [0.55, 0.57, 0.6, 1], 0.1),
        ("plate", PLATE_RADIUS, PLATE_TOP / 2, PLATE_XY, [0.95, 0.95, 0.97, 1], 1.0),
    ):
        world.add_geom(
            name=name,
            type=CYLINDER,
            size=[radius, half_height, 0],
            pos=[*xy, half_height],
            rgba=rgba,
            friction=[friction, 0.005, 0.0001],  # MuJoCo's default torsional and rolling terms
        )
    r4 = lambda v: round(float(v), 4)  # noqa: E731  (the rim is laid out to 0.1 mm)
    for i, a in enumerate(np.linspace(0, 2 * np.pi, 16, endpoint=False)):
        rim = world.add_geom(
            name=f"plate_rim{i}",
            type=BOX,
            size=[0.004, r4(PLATE_RADIUS * np.tan(np.pi / 16)), 0.008],
            pos=[
                r4(PLATE_XY[0] + PLATE_RADIUS * np.cos(a)),
                r4(PLATE_XY[1] + PLATE_RADIUS * np.sin(a)),
                0.008,
            ],
            rgba=[0.92, 0.92, 0.95, 1],
        )
        rim.alt.type, rim.alt.euler = mujoco.mjtOrientation.mjORIENTATION_EULER, [0, 0, r4(a)]


def _add_half(body: mujoco.MjsBody, sign: int, cells) -> None:
    """One half of the chip: its inertia, its end cap and the facets of its side of the saddle."""
    body.explicitinertial = True
    body.ipos, body.mass, body.inertia = [0, sign * 0.012, 0.002], CHIP_MASS / 2, [2e-7, 1e-7, 2e-7]
    cap = "b" if sign > 0 else "a"
    body.add_geom(
        name=f"chip_end_{cap}",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname=f"chip_cap_{cap}",
        pos=[0, sign * CAP_NOMINAL[0], CAP_NOMINAL[1]],
        rgba=[*CHIP_RGBA],
        **CAP_CONTACT,
    )
    a, b = LENGTH_RANGE[1] / 2, LENGTH_RANGE[1] * WIDTH_RATIO_RANGE[1] / 2
    for n, u, v in cells:
        # placed off the body origin: a geom compiled at the origin is flagged "same frame as the
        # body" and MuJoCo would then ignore the per-chip geom_pos written at reset
        body.add_geom(
            name=f"chip_facet{n}",
            type=BOX,
            size=[0.003, 0.003, CHIP_THICKNESS / 2],
            group=1,
            pos=[round(float(b * v), 4), round(float(a * u), 4), 0.001],
            contype=0,
            conaffinity=0,
            rgba=[*CHIP_RGBA],
            mass=0,
        )


def build(spec: mujoco.MjSpec) -> None:
    """Add the holder, the plate and the chip (two halves on a sprung slide joint)."""
    for cap, sign in (("a", -1), ("b", 1)):
        spec.add_mesh(name=f"chip_cap_{cap}", uservert=cap_vertices(sign))
    _add_plate(spec.worldbody)
    chip = spec.worldbody.add_body(name="chip", pos=[*CHIP_XY, STAND_TOP + 0.001])
    chip.add_freejoint(name="chip_free")
    chip.add_geom(
        name="chip_core",
        type=BOX,
        size=[0.008, 0.008, 0.0008],
        friction=[0.1, 0.005, 0.0001],
        rgba=[*CHIP_RGBA],
        group=2,
    )
    halves = [
        [(n, u, v) for n, (u, v, _, _) in enumerate(CELLS) if (u >= 0) == side] for side in (0, 1)
    ]
    _add_half(chip, -1, halves[0])
    chip_b = chip.add_body(name="chip_b")
    chip_b.add_joint(
        name="chip_flex",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 1, 0],
        stiffness=[1000, 0, 0],
        damping=[1, 0, 0],
        armature=0.002,
        range=[-0.008, 0.001],
    )
    _add_half(chip_b, 1, halves[1])
