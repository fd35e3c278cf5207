"""The insertion scene: a puzzle box with three polygonal holes, built from boxes, and a peg.

The box has a round target hole (1.5 mm radial clearance) and square and triangular distractor
holes the peg also fits into. MuJoCo collides convex geoms only, so the holed top plate is tiled
from boxes (`holed_cell`). The box is a mocap body, so each reset can move it.
"""

from __future__ import annotations

import mujoco
import numpy as np

# --- geometry (metres, world frame; z up, the table at z = 0, the "robot base" at the origin) ---
PEG_RADIUS = 0.010
PEG_HALF_LENGTH = 0.040
PEG_MASS = 0.03
HOLE_INRADIUS = 0.0115  # round hole, a 16-gon: 1.5 mm radial clearance on its flats
CLEARANCE = HOLE_INRADIUS - PEG_RADIUS
BOX_HALF = 0.08  # the box is 16 x 16 cm
BOX_TOP = 0.06  # height of the top surface
PLATE_HALF_THICK = 0.015  # the holes are 3 cm deep (the plate), a solid block under it
CELL_HALF = 0.04  # the top is 2 x 2 cells, three of them with a hole
HOLES = {  # box-local cell centre, polygon (sides, inradius, rotation), frame half-size
    "round": ((-0.04, -0.04), (16, HOLE_INRADIUS, np.pi / 16), 0.020),
    "square": ((0.04, -0.04), (4, 0.0125, np.pi / 4), 0.0155),
    "triangle": ((-0.04, 0.04), (3, 0.0125, np.pi / 2), 0.027),
}
SOLID_CELL = (0.04, 0.04)
BOX_CORNER = 0.25  # Table 2: the box sits at (+-25 cm, +-25 cm)
PEG_FIXED_RADIUS = 0.15  # test set: the peg 15 cm from the base at -60, 0, +60 degrees
PEG_MAX_RADIUS = 0.20  # "within 25 cm of the base", kept off the box corners


def regular_polygon(sides: int, inradius: float, rotation: float = 0.0) -> np.ndarray:
    """(sides, 2) counter-clockwise vertices of a regular polygon centred at the origin."""
    circumradius = inradius / np.cos(np.pi / sides)
    angles = rotation + np.arange(sides) * 2 * np.pi / sides
    return np.stack([circumradius * np.cos(angles), circumradius * np.sin(angles)], axis=1)


def holed_cell(
    polygon: np.ndarray, frame_half: float
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Boxes (centre xy, half sizes xy, yaw) that tile a square cell minus a convex polygonal hole.

    MuJoCo collides convex geoms only, so the plate is built as a square frame around the hole
    plus, per polygon edge, slabs whose inner face lies on the edge: the union of the edges'
    outer half-planes is exactly the outside of a convex polygon. Slabs are split along the edge
    until none pokes out of the cell (so no slab can reach into a neighbouring hole).
    """
    h, a = CELL_HALF, frame_half
    w = (h - a) / 2
    boxes = [
        (np.array([0.0, a + w]), np.array([h, w]), 0.0),
        (np.array([0.0, -a - w]), np.array([h, w]), 0.0),
        (np.array([a + w, 0.0]), np.array([w, a]), 0.0),
        (np.array([-a - w, 0.0]), np.array([w, a]), 0.0),
    ]
    depth_samples = np.linspace(0.0, 3.0 * a, 300)
    for p, q in zip(polygon, np.roll(polygon, -1, axis=0)):
        tangent = (q - p) / np.linalg.norm(q - p)
        normal = np.array([tangent[1], -tangent[0]])  # outward for a counter-clockwise polygon
        offset = float(normal @ p)
        corners = np.array([[-a, -a], [a, -a], [a, a], [-a, a]])
        along = corners @ tangent
        for pieces in range(1, 16):
            slabs, inside_cell = [], True
            cuts = np.linspace(along.min(), along.max(), pieces + 1)
            for u0, u1 in zip(cuts[:-1], cuts[1:]):
                # how far the inner square reaches beyond the edge line within this strip
                u = np.linspace(u0, u1, 9)[:, None, None]
                pts = tangent * u + normal * (offset + depth_samples[None, :, None])
                reach = depth_samples[np.all(np.abs(pts) <= a + 1e-12, axis=-1).any(axis=0)]
                if reach.size == 0:
                    continue
                depth = float(reach.max()) + 1e-3
                centre = tangent * (u0 + u1) / 2 + normal * (offset + depth / 2)
                half = np.array([(u1 - u0) / 2 + 5e-4, depth / 2])
                for su in (-1, 1):
                    for sv in (-1, 1):
                        corner = centre + tangent * su * half[0] + normal * sv * half[1]
                        inside_cell &= bool(np.all(np.abs(corner) <= h))
                slabs.append((centre, half, float(np.arctan2(tangent[1], tangent[0]))))
            if inside_cell:
                break
        boxes.extend(slabs)
    return boxes


def puzzle_box_cells() -> list[tuple[str | None, np.ndarray, np.ndarray, float]]:
    """All top-plate boxes of the puzzle box in its own frame, with the hole whose cell each
    tiles (None: the solid cell): (hole, centre xy, half sizes xy, yaw)."""
    geoms = [(None, np.array(SOLID_CELL), np.array([CELL_HALF, CELL_HALF]), 0.0)]
    for hole, (centre, (sides, inradius, rotation), frame_half) in HOLES.items():
        for c, half, yaw in holed_cell(regular_polygon(sides, inradius, rotation), frame_half):
            geoms.append((hole, c + np.asarray(centre), half, yaw))
    return geoms


def puzzle_box_geoms() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """All top-plate boxes of the puzzle box in its own frame: (centre xy, half sizes xy, yaw)."""
    return [(c, half, yaw) for _, c, half, yaw in puzzle_box_cells()]


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def hole_centres(box_xy, box_yaw: float) -> dict[str, np.ndarray]:
    """World xy of each hole's centre for a box at `box_xy` turned by `box_yaw`."""
    rot = yaw_matrix(box_yaw)
    return {k: np.asarray(box_xy) + rot @ np.asarray(v[0]) for k, v in HOLES.items()}


# Every box geom: rigid, slightly slippery; positions at 1 um, yaw quaternions at 1e-8, the
# precision the scene has always had, so the compiled model does not change.
BOX_CONTACT = dict(
    contype=1, conaffinity=1, friction=[0.3, 0.005, 0.0001], solref=[0.004, 1], condim=3
)
BOX_RGBA = [0.78, 0.62, 0.42, 1]
# Each hole's cell in a colour of its own, as on a child's shape sorter (`build(spec,
# colours=True)`; off by default; `benchmarks/hole_colours.py`). At the small size's 96 px a 23 mm
# hole is 3-4 px wide, too few to tell a circle from a square; an 8 cm cell's colour can be told
# from across the table. Only the colour changes: no contact and no GelSight depth image does.
# Measured (300 pretraining episodes at 96 px): the hole placed better only as the peg is lowered
# toward it (RMSE 16-17 mm against 22-24 at 160 px plain), not in the carry nor over the hole
# (results/insertion/investigation.md, section 32).
CELL_RGBA = {
    "round": [0.80, 0.22, 0.18, 1],
    "square": [0.25, 0.68, 0.30, 1],  # green: the peg is blue
    "triangle": [0.90, 0.80, 0.22, 1],
}


def add_puzzle_box(spec: mujoco.MjSpec, name: str = "puzzle_box", colours: bool = False) -> None:
    """The box (a mocap body) and its geoms, in the box class of geom defaults; with `colours`,
    each hole's cell in its own colour (`CELL_RGBA`)."""
    default = spec.add_default(name, spec.default)
    for key, value in BOX_CONTACT.items():
        setattr(default.geom, key, value)
    default.geom.rgba = BOX_RGBA
    body = spec.worldbody.add_body(name=name, mocap=True, pos=[0.25, 0.25, 0])
    base_half = round((BOX_TOP - 2 * PLATE_HALF_THICK) / 2, 5)
    body.add_geom(
        name=f"{name}_base",
        default=default,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[0, 0, base_half],
        size=[BOX_HALF, BOX_HALF, base_half],
        rgba=[0.18, 0.14, 0.10, 1],
    )
    z = round(BOX_TOP - PLATE_HALF_THICK, 5)
    for i, (hole, c, half, yaw) in enumerate(puzzle_box_cells()):
        geom = body.add_geom(
            name=f"{name}_top{i}",
            default=default,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[round(float(c[0]), 6), round(float(c[1]), 6), z],
            size=[round(float(half[0]), 6), round(float(half[1]), 6), PLATE_HALF_THICK],
            quat=[round(float(np.cos(yaw / 2)), 8), 0, 0, round(float(np.sin(yaw / 2)), 8)],
        )
        if colours and hole is not None:
            geom.rgba = CELL_RGBA[hole]


def add_peg(spec: mujoco.MjSpec, name: str = "peg") -> None:
    """The peg: a free cylinder standing on the table."""
    body = spec.worldbody.add_body(name=name, pos=[0.15, 0, PEG_HALF_LENGTH])
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[PEG_RADIUS, PEG_HALF_LENGTH, 0],
        mass=PEG_MASS,
        friction=[0.3, 0.005, 0.0001],
        solref=[0.004, 1],
        condim=3,
        rgba=[0.15, 0.35, 0.8, 1],
    )


def build(spec: mujoco.MjSpec, colours: bool = False) -> None:
    """Add the puzzle box (its holes' cells coloured if `colours`) and the peg to the gripper's
    spec."""
    add_puzzle_box(spec, colours=colours)
    add_peg(spec)
