"""Does the wrist camera see the target hole while the demonstrations carry the peg toward it?

    python benchmarks/hole_in_view.py --data runs/insertion_500demos.zarr

For every frame of an insertion store where the peg is carried (gripper closed on it, TCP above
100 mm), the target hole's centre is projected into the wrist camera (its pose taken from the
simulation, fixed to the gripper; its vertical field of view the task's), and the frames are
binned by the TCP's horizontal distance to the hole. Per bin: the share of frames whose hole
centre falls inside the image, and the hole's apparent diameter in pixels at the policy's image
size. `--pixels` and `--fovy` ask the same of another image size or lens
(the projection is geometry: nothing is rendered).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gelfusion.collect import store_scenarios  # noqa: E402
from gelfusion.data.episodes import EpisodeStore  # noqa: E402
from gelfusion.geometry import axis_angle_to_matrix  # noqa: E402
from gelfusion.machine import describe  # noqa: E402
from gelfusion.schema import EEF_POS, EEF_ROT, GRIPPER  # noqa: E402
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, HOLE_INRADIUS, hole_centres  # noqa: E402

BINS_MM = (0, 10, 30, 60, 100, 150, 250, 600)
CARRY_Z = 0.100  # m: TCP above this with the gripper closed on the peg


def wrist_camera_in_tcp(size: str = "small") -> tuple[np.ndarray, np.ndarray, float, tuple]:
    """The wrist camera's position and rotation in the TCP frame, its fovy (deg), image (H, W)."""
    from gelfusion.sim import make_env
    from gelfusion.sim.tasks.insertion.scenarios import test_scenarios

    env = make_env("insertion", size=size)
    raw = env.unwrapped
    env.reset(seed=0, options={"scenario": test_scenarios()[0]})
    p, R = raw.tcp_pose()
    cam = raw.wrist_cam
    cp, cR = raw.data.cam_xpos[cam].copy(), raw.data.cam_xmat[cam].reshape(3, 3).copy()
    fovy = float(raw.model.cam_fovy[cam])
    shape = tuple(raw.config.camera_size[::-1])
    env.close()
    return R.T @ (cp - p), R.T @ cR, fovy, shape


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path, help="an insertion episode store")
    parser.add_argument(
        "--pixels", type=int, default=96, help="the policy's image height (small: 96)"
    )
    parser.add_argument(
        "--fovy",
        type=float,
        default=None,
        help="another lens: vertical field of view in degrees (default: the task's camera)",
    )
    args = parser.parse_args(argv)

    store = EpisodeStore(args.data)
    scenarios = store_scenarios(store, task="insertion")
    cam_p, cam_R, fovy, (h, w) = wrist_camera_in_tcp()
    fovy = fovy if args.fovy is None else args.fovy
    focal = 0.5 * args.pixels / np.tan(np.deg2rad(fovy) / 2)  # px at the policy's image size
    half = 0.5 * args.pixels * w / h
    all_pos, all_rot, all_width = (
        store.read(k).astype(np.float64) for k in (EEF_POS, EEF_ROT, GRIPPER)
    )
    dist, inside, diameter = [], [], []
    for i, sc in enumerate(scenarios):
        a, b = store.episode_bounds(i)
        hole = np.array([*hole_centres(sc.box_xy, sc.box_yaw)["round"], BOX_TOP])
        pos, rot, width = all_pos[a:b], all_rot[a:b], all_width[a:b, 0]
        closed = width < 0.9 * width[0]  # the episodes start with the gripper open
        for t in np.flatnonzero(closed & (pos[:, 2] > CARRY_Z)):
            R = axis_angle_to_matrix(rot[t])
            cam_world, R_cam = pos[t] + R @ cam_p, R @ cam_R
            local = R_cam.T @ (hole - cam_world)  # MuJoCo cameras look along -z, y up
            depth = -local[2]
            dist.append(1000 * np.linalg.norm(pos[t, :2] - hole[:2]))
            if depth <= 0:
                inside.append(False)
                diameter.append(0.0)
                continue
            u, v = focal * local[0] / depth, focal * local[1] / depth
            inside.append(abs(u) < half and abs(v) < 0.5 * args.pixels)
            diameter.append(2 * HOLE_INRADIUS * focal / depth)
    dist, inside, diameter = map(np.asarray, (dist, inside, diameter))
    print(f"machine: {describe(1)}")
    print(
        f"store {args.data}: {store.n_episodes} episodes, {len(dist)} carried frames; wrist camera "
        f"fovy {fovy:.0f} deg, {args.pixels} px high"
    )
    print()
    print(
        "| TCP to hole (xy, mm) | carried frames | hole centre in the image | hole diameter, median px |"
    )
    print("|---|---|---|---|")
    for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:]):
        m = (dist >= lo) & (dist < hi)
        if not m.any():
            continue
        seen = diameter[m & inside]
        px = f"{np.median(seen):.1f}" if len(seen) else "-"
        print(f"| {lo}-{hi} | {m.sum()} | {inside[m].mean():.0%} | {px} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
