"""How much of the target hole the wrist camera sees while the expert brings the peg down onto it.

    python benchmarks/hole_occlusion.py --episodes 20 [--grasp-offset 0.006] [--seed 0]
    python benchmarks/hole_occlusion.py --camera-pos 0.062 0 -0.095 --camera-tilt 20   # the mount

`hole_in_view.py` asks whether the hole's centre projects into the image; this asks whether
anything stands in front of it. The scripted expert (privileged contact) plays training scenarios
(`train_scenarios(n, seed)`, the demonstrations' mix) and, at every control step with the peg held
within 600 mm (xy) of the hole's centre, rays are cast (`mujoco.mj_ray`) from the wrist camera to
points spread over the hole's opening (a disc of its inradius just above the box top). A point is
seen when it lies in the camera's field of view and nothing is hit before it; a point behind the
peg, a finger or the gripper's own body (its wrist and palm) is hidden. Per bin of the TCP's
distance to the hole and per expert phase: the median share of the opening seen, the share of
steps that see less than a quarter of it, and what hides the rest. `--camera-pos` (m, in the gripper's body frame) and
`--camera-tilt` (degrees: the view axis turned from the approach axis toward the gripper's axis)
ask the same of another camera mount; `gripper.xml`'s is (0.062, 0, -0.095) and 20 degrees.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter, defaultdict
from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gelfusion.machine import describe  # noqa: E402
from gelfusion.sim import make_env  # noqa: E402
from gelfusion.sim.env import wrist_camera_quat  # noqa: E402
from gelfusion.sim.tasks import insertion  # noqa: E402
from gelfusion.sim.tasks.insertion.scene import (  # noqa: E402
    BOX_TOP,
    HOLE_INRADIUS,
    PEG_HALF_LENGTH,
)

BINS_MM = (0, 5, 10, 20, 40, 60, 100, 150, 250, 600)
PEG_PHASES = ("approach", "descend", "settle", "close")  # the expert's phases before the grasp
RADII = (0.0, 0.35, 0.7, 0.95)  # of the inradius: the opening's sample rings
ANGLES = 12  # samples per ring


def opening_points(centre_xy: np.ndarray) -> np.ndarray:
    """(N, 3) points over the hole's opening, 0.1 mm above the box top."""
    pts = [np.array([0.0, 0.0])]
    for r in RADII[1:]:
        a = np.arange(ANGLES) * 2 * np.pi / ANGLES
        pts.extend(r * HOLE_INRADIUS * np.stack([np.cos(a), np.sin(a)], 1))
    xy = np.asarray(centre_xy) + np.asarray(pts)
    return np.c_[xy, np.full(len(xy), BOX_TOP + 1e-4)]


def mount_camera(raw, pos, tilt_deg: float) -> None:
    """Move the wrist camera to `pos` (gripper body frame, m), its view axis turned `tilt_deg`
    from the approach axis toward the gripper's axis (`gripper.xml`'s xyaxes at 20 degrees)."""
    raw.model.cam_pos[raw.wrist_cam] = pos
    raw.model.cam_quat[raw.wrist_cam] = wrist_camera_quat(tilt_deg)


def seen_by_camera(raw, points: np.ndarray, own: str | None = None) -> tuple[np.ndarray, list[str]]:
    """(N,) bool: each point in the wrist camera's view with nothing in front of it (a point of
    body `own` may be hit on that body's surface); and, per hidden point in view, the body that
    hides it ("" for points out of view)."""
    m, d, cam = raw.model, raw.data, raw.wrist_cam
    pos, R = d.cam_xpos[cam].copy(), d.cam_xmat[cam].reshape(3, 3)
    h, w = raw.config.camera_size
    tan_y = np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    seen, blockers = np.zeros(len(points), bool), []
    geom = np.zeros(1, np.int32)
    for k, p in enumerate(points):
        local = R.T @ (p - pos)  # MuJoCo cameras look along -z, y up
        depth = -local[2]
        in_view = (
            depth > 0 and abs(local[1] / depth) < tan_y and abs(local[0] / depth) < tan_y * w / h
        )
        if not in_view:
            blockers.append("")
            continue
        dist = np.linalg.norm(p - pos)
        hit = mujoco.mj_ray(m, d, pos, (p - pos) / dist, None, 1, -1, geom)
        body = (
            ""
            if hit < 0
            else mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[geom[0]])
        )
        if hit < 0 or hit > dist - 1e-5 or (own is not None and body == own):
            seen[k] = True
        else:
            blockers.append(body or "world")
    return seen, blockers


def peg_points(info: dict) -> np.ndarray:
    """(5, 3) points on the peg's axis, from its lower end to its upper end."""
    tip, axis = np.asarray(info["peg_tip"]), np.asarray(info["peg_axis"])
    return tip + np.linspace(0.0, 2 * PEG_HALF_LENGTH, 5)[:, None] * axis


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="training scenarios played")
    parser.add_argument("--seed", type=int, default=0, help="scenario seed (collect's --seed)")
    parser.add_argument(
        "--grasp-offset", type=float, default=0.0, help="as collect's (m; default 0: centred)"
    )
    parser.add_argument(
        "--camera-size", type=int, nargs=2, default=None, metavar=("H", "W"), help="as collect's"
    )
    parser.add_argument(
        "--camera-pos",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="another wrist camera position (m, gripper body frame; default gripper.xml's)",
    )
    parser.add_argument(
        "--camera-tilt",
        type=float,
        default=20.0,
        help="with --camera-pos: degrees from the approach axis toward the gripper's axis",
    )
    args = parser.parse_args(argv)

    env = make_env("insertion", camera_size=args.camera_size)
    raw = env.unwrapped
    if args.camera_pos is not None:
        mount_camera(raw, args.camera_pos, args.camera_tilt)
    cam = raw.wrist_cam
    mount = (raw.model.cam_pos[cam].round(4).tolist(), raw.model.cam_quat[cam].round(4).tolist())
    rows = []  # (distance mm, phase, share seen, Counter of blockers, scenario category)
    peg_rows = []  # before the grasp: (phase, share of the peg seen, Counter of blockers)
    successes = 0
    try:
        for i, sc in enumerate(insertion.train_scenarios(args.episodes, seed=args.seed)):
            expert = insertion.Expert(seed=i, grasp_offset=args.grasp_offset)
            obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
            expert.reset(raw)
            while True:
                action = expert.act(obs, info)
                obs, _, terminated, truncated, info = env.step(action)
                hole = np.asarray(info["target_hole"])
                tcp = np.asarray(obs["robot0_eef_pos"], dtype=np.float64)
                near = 1000 * np.linalg.norm(tcp[:2] - hole)
                if info["held"] and near < BINS_MM[-1]:
                    seen, blockers = seen_by_camera(raw, opening_points(hole))
                    rows.append(
                        (
                            near,
                            expert.phase,
                            seen.mean(),
                            Counter(b for b in blockers if b),
                            sc.category,
                        )
                    )
                elif not info["held"] and expert.phase in PEG_PHASES:
                    seen, blockers = seen_by_camera(raw, peg_points(info), own="peg")
                    peg_rows.append((expert.phase, seen.mean(), Counter(b for b in blockers if b)))
                if terminated or truncated:
                    successes += bool(info.get("success"))
                    break
    finally:
        env.close()

    print(f"machine: {describe(1)}")
    h, w = raw.config.camera_size
    print(
        f"{args.episodes} expert episodes ({successes} inserted), grasp offset up to "
        f"{1000 * args.grasp_offset:g} mm, wrist camera {h} x {w} px at {mount[0]} (quat "
        f"{mount[1]}); {len(rows)} steps with the "
        f"peg held within {BINS_MM[-1]} mm of the hole; {len(opening_points(np.zeros(2)))} points "
        "over the opening"
    )
    dist = np.array([r[0] for r in rows])
    share = np.array([r[2] for r in rows])

    def line(label, mask):
        hidden = Counter()
        for r, keep in zip(rows, mask):
            if keep:
                hidden.update(r[3])
        total = sum(hidden.values()) or 1
        what = ", ".join(f"{b} {c / total:.0%}" for b, c in hidden.most_common(3)) or "-"
        s = share[mask]
        print(f"| {label} | {mask.sum()} | {np.median(s):.0%} | {(s < 0.25).mean():.0%} | {what} |")

    print()
    print(
        "| TCP to hole (xy, mm) | steps | opening seen, median | steps seeing < 25 % | hidden by |"
    )
    print("|---|---|---|---|---|")
    for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:]):
        m = (dist >= lo) & (dist < hi)
        if m.any():
            line(f"{lo}-{hi}", m)
    print()
    print("| expert phase | steps | opening seen, median | steps seeing < 25 % | hidden by |")
    print("|---|---|---|---|---|")
    by_phase = defaultdict(list)
    for k, r in enumerate(rows):
        by_phase[r[1]].append(k)
    for phase, ks in by_phase.items():
        m = np.zeros(len(rows), bool)
        m[ks] = True
        line(phase, m)
    print()
    print("By scenario category (the box's corner and rotation), lift / transport")
    print()
    print(
        "| category | box xy (m) | lift steps | lift: seeing < 25 % | transport steps | transport: seeing < 25 % |"
    )
    print("|---|---|---|---|---|---|")
    for cat in dict.fromkeys(r[4] for r in rows):
        cells = []
        for phase in ("lift", "transport"):
            s = np.array([r[2] for r in rows if r[4] == cat and r[1] == phase])
            cells += [str(len(s)), f"{(s < 0.25).mean():.0%}" if len(s) else "-"]
        corner = insertion.scenarios.TABLE2.get(int(cat[3:])) if cat.startswith("rot") else None
        where = "anywhere" if corner is None else f"{corner[0]:+.2f}, {corner[1]:+.2f}"
        print(f"| {cat} | {where} | {' | '.join(cells)} |")
    print()
    print("The peg before the grasp (5 points on its axis; hits on the peg itself count as seen)")
    print()
    print("| expert phase | steps | peg seen, median | steps seeing < 60 % | hidden by |")
    print("|---|---|---|---|---|")
    for phase in PEG_PHASES:
        got = [r for r in peg_rows if r[0] == phase]
        if not got:
            continue
        hidden = Counter()
        for r in got:
            hidden.update(r[2])
        total = sum(hidden.values()) or 1
        what = ", ".join(f"{b} {c / total:.0%}" for b, c in hidden.most_common(3)) or "-"
        s = np.array([r[1] for r in got])
        print(f"| {phase} | {len(got)} | {np.median(s):.0%} | {(s < 0.6).mean():.0%} | {what} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
