"""Where insertion trials took the gripper: the approach to the peg, the height, the phase reached.

    python benchmarks/insertion_approach.py RUN/eval/insertion [MORE_EVAL_DIRS ...] [--demos STORE]

Reads each evaluation's `results.json` (`gelfusion eval --task insertion`) and prints one row per
directory: successes, the median over trials of the TCP's closest approach to the peg in xy, the
trials that came within 10 mm of it, the median lowest TCP height (the expert grasps with the TCP at
72 mm, 8 mm below the peg's top), how many trials reached the transport and the align phases, and
the failure modes: the figures of `results/insertion/investigation.md`, sections 6-9. `--hole`
The carry column is the median over trials of the TCP's median height while it carries the peg
(gripper under 30 mm, the TCP above 100 mm and more than 3 cm from the hole in xy): the expert
carries the peg's tip 40 mm over the box top. `--hole` adds a row per trial that reached the align phase: the TCP's closest approach to the target hole's
centre in xy, the steps spent within 3 cm of it, the lowest TCP there and the steps that rose by
more than a millimetre (a back-off), as section 9 quotes them.

"Closed at" is where the gripper first read closed (width under 30 mm): the median over the trials
that closed of the TCP's xy gap to the peg's start and of its height, and how many closed. The
expert closes within about 1 mm of the peg's axis at 72 mm; a close further off than the peg's
radius (10 mm) closes a finger on the peg's side or beside it.

"Carried to the hole" is the closest the TCP came in xy, holding the peg above 100 mm, to where it
should put the peg in: the target hole's centre, or, with `--demos STORE` (the store whose episodes
an over-fit check replays, `gelfusion eval --scenarios train`), to where that scenario's
demonstration had the TCP when it last held the peg, which includes its grasp's offset (sections
23-24): median, range and the trials that carried.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NEAR_MM = 10.0
HOLE_ZONE_MM = 30.0
HELD_MM = 30.0  # gripper width below which the peg is held (open 45 mm, closed on it ~18 mm)
LIFTED_MM = 100.0  # TCP height above which a held peg is off the table (grasp at 72 mm)
RELEASED_MM = 25.0  # width (mm) below which the carry to the hole counts the peg as held


def hole_xy(trial: dict) -> np.ndarray:
    """The trial's target hole centre in xy, mm."""
    from gelfusion.sim.tasks.insertion.judge import InsertionProgress
    from gelfusion.sim.tasks.insertion.scenarios import Scenario

    return np.asarray(InsertionProgress.start(Scenario(**trial["scenario"])).target)[:2] * 1000


def carry_height(trial: dict) -> float | None:
    """Median TCP height (mm) over the frames that carry the peg away from the hole, or None."""
    path = np.asarray(trial["tcp_path"], dtype=float)  # (T, 4) mm
    far = np.linalg.norm(path[:, :2] - hole_xy(trial), axis=1) > HOLE_ZONE_MM
    carried = (path[:, 3] < HELD_MM) & (path[:, 2] > LIFTED_MM) & far
    return float(np.median(path[carried, 2])) if carried.any() else None


def demo_goals(store_path: Path) -> dict[int, np.ndarray]:
    """Scenario seed -> the xy (mm) of the demonstration's TCP at the last frame it held the peg:
    the peg in the hole, as that episode's grasp put it there."""
    from gelfusion.data.episodes import EpisodeStore
    from gelfusion.errors import GelfusionError
    from gelfusion.schema import EEF_POS, GRIPPER

    try:
        store = EpisodeStore(store_path)
        goals = {}
        for i in range(store.n_episodes):
            ep = store.get_episode(i, [EEF_POS, GRIPPER])
            width = ep[GRIPPER].reshape(-1) * 1000.0  # (T,) mm
            held = np.flatnonzero(width < RELEASED_MM)
            if held.size:
                goals[int(store.episode_meta(i)["seed"])] = ep[EEF_POS][held[-1], :2] * 1000.0
    except GelfusionError as e:
        raise SystemExit(f"--demos: {e}") from None
    return goals


def carried_to(trial: dict, goal: np.ndarray) -> float | None:
    """Closest xy approach (mm) to `goal` while holding the peg above `LIFTED_MM`, or None."""
    path = np.asarray(trial["tcp_path"], dtype=float)  # (T, 4) mm
    held = (path[:, 3] < RELEASED_MM) & (path[:, 2] > LIFTED_MM)
    return float(np.linalg.norm(path[held, :2] - goal, axis=1).min()) if held.any() else None


def approach(trial: dict) -> tuple[float, float]:
    """(closest xy approach to the peg, lowest TCP height) of one trial record, in mm."""
    path = np.asarray(trial["tcp_path"], dtype=float)  # (T, 4): x, y, z, width in mm
    peg = np.asarray(trial["scenario"]["peg_xy"], dtype=float) * 1000.0
    gaps = np.linalg.norm(path[:, :2] - peg, axis=1)  # the peg's start; it moves once held
    return float(gaps.min()), float(path[:, 2].min())


def first_close(trial: dict) -> tuple[float, float] | None:
    """(xy gap to the peg's start, TCP height) in mm where the gripper first read closed, or None."""
    path = np.asarray(trial["tcp_path"], dtype=float)  # (T, 4): x, y, z, width in mm
    closed = np.flatnonzero(path[:, 3] < HELD_MM)
    if not closed.size:
        return None
    peg = np.asarray(trial["scenario"]["peg_xy"], dtype=float) * 1000.0
    i = closed[0]
    return float(np.linalg.norm(path[i, :2] - peg)), float(path[i, 2])


def summary(results_dir: Path, goals: dict[int, np.ndarray] | None = None) -> dict:
    """The row of one evaluation directory (the phase funnel and failures as `gelfusion eval`
    counted them); `goals` (`demo_goals`) measures the carry to the demonstrations' holes."""
    path = results_dir / "results.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no results.json (expected a `gelfusion eval` output directory)")
    results = json.loads(path.read_text())
    if results.get("task") != "insertion":
        raise SystemExit(f"{path}: task {results.get('task')!r}, expected 'insertion'")
    closest, lowest = np.array([approach(t) for t in results["per_trial"]]).T
    carries = [c for c in map(carry_height, results["per_trial"]) if c is not None]
    closes = np.array([c for c in map(first_close, results["per_trial"]) if c is not None])
    to_hole = []
    for t in results["per_trial"]:
        if goals is None:
            goal = hole_xy(t)
        elif (goal := goals.get(int(t["scenario"]["seed"]))) is None:
            raise SystemExit(
                f"{path}: scenario seed {t['scenario']['seed']} is no episode of the --demos store"
            )
        if (d := carried_to(t, goal)) is not None:
            to_hole.append(d)
    return {
        "dir": str(results_dir),
        "trials": results["trials"],
        "success": results["successes"],
        "closest_mm": float(np.median(closest)),
        "near": int((closest < NEAR_MM).sum()),
        "lowest_mm": float(np.median(lowest)),
        "carry_mm": float(np.median(carries)) if carries else None,
        "close_mm": [float(v) for v in np.median(closes, axis=0)] if len(closes) else None,
        "closed": len(closes),
        "carried": len(carries),
        "to_hole_mm": [float(np.median(to_hole)), min(to_hole), max(to_hole)] if to_hole else None,
        "to_hole_trials": len(to_hole),
        "to_hole_ref": "hole centre" if goals is None else "demonstration",
        "transport": results["phases_reached"]["transport"],
        "align": results["phases_reached"]["align"],
        "failures": {k: n for k, n in results["failure_modes"].items() if n},
    }


def at_hole(results_dir: Path) -> list[dict]:
    """Per trial that reached align: how the TCP behaved within 3 cm of the target hole."""
    results = json.loads((results_dir / "results.json").read_text())
    rows = []
    for i, t in enumerate(results["per_trial"]):
        if t["phase"] not in ("align", "insert", "release"):
            continue
        hole = hole_xy(t)
        path = np.asarray(t["tcp_path"], dtype=float)  # (T, 4) mm
        gaps = np.linalg.norm(path[:, :2] - hole, axis=1)
        near = gaps < HOLE_ZONE_MM
        if not near.any():
            continue
        z = path[near, 2]
        rows.append(
            {
                "trial": i,
                "closest_mm": float(gaps.min()),
                "steps_near": int(near.sum()),
                "lowest_mm": float(z.min()),
                # steps within the zone whose previous step was in it too (a re-entry is no rise)
                "rising_steps": int(((np.diff(path[:, 2]) > 1.0) & near[1:] & near[:-1]).sum()),
                "failure": t["failure_mode"],
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="+", type=Path, help="gelfusion eval output directories")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.add_argument("--hole", action="store_true", help="also the trials' behaviour at the hole")
    p.add_argument(
        "--demos",
        type=Path,
        help="the store an over-fit check replayed: carry measured to its demonstrations' holes",
    )
    args = p.parse_args(argv)
    goals = demo_goals(args.demos) if args.demos else None
    rows = [summary(d, goals) for d in args.dirs]
    holes = {str(d): at_hole(d) for d in args.dirs} if args.hole else {}
    if args.json:
        print(json.dumps({"rows": rows, "at_hole": holes} if args.hole else rows, indent=1))
        return 0
    ref = "the demonstrations' hole" if goals is not None else "the hole"
    print(
        "| eval | success | closest | within 10 mm | lowest TCP | closed at: gap, height (trials) "
        "| carry (trials) "
        f"| carried to {ref} (range, trials) "
        "| transport / align | failures |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        fails = ", ".join(f"{n} {k}" for k, n in sorted(r["failures"].items()))
        carry = f"{r['carry_mm']:.0f} mm ({r['carried']})" if r["carried"] else "-"
        close = "-"
        if r["closed"]:
            close = f"{r['close_mm'][0]:.1f} mm, {r['close_mm'][1]:.0f} mm ({r['closed']})"
        to_hole = "-"
        if r["to_hole_mm"]:
            med, lo, hi = r["to_hole_mm"]
            to_hole = f"{med:.0f} mm ({lo:.0f}-{hi:.0f}, {r['to_hole_trials']})"
        print(
            f"| {r['dir']} | {r['success']}/{r['trials']} | {r['closest_mm']:.0f} mm | "
            f"{r['near']}/{r['trials']} | {r['lowest_mm']:.0f} mm | {close} | {carry} | {to_hole} | "
            f"{r['transport']} / {r['align']} | {fails} |"
        )
    for d, trials in holes.items():
        print(
            f"\nat the hole, {d}: trial | closest to its centre | steps within 3 cm | lowest TCP "
            "| rising steps | failure"
        )
        for h in trials:
            print(
                f"{h['trial']:5d} | {h['closest_mm']:.1f} mm | {h['steps_near']} | "
                f"{h['lowest_mm']:.0f} mm | {h['rising_steps']} | {h['failure']}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
