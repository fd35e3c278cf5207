"""Where insertion trials took the gripper: the approach to the peg, the height, the phase reached.

    python benchmarks/insertion_approach.py RUN/eval/insertion [MORE_EVAL_DIRS ...]

Reads each evaluation's `results.json` (`gelfusion eval --task insertion`) and prints one row per
directory: successes, the median over trials of the TCP's closest approach to the peg in xy, the
trials that came within 10 mm of it, the median lowest TCP height (the expert grasps with the TCP at
72 mm, 8 mm below the peg's top), how many trials reached the transport and the align phases, and
the failure modes: the figures of `results/insertion/investigation.md`, sections 6-8.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from gelfusion.sim.contract import get_task

PHASES = get_task("insertion").phases  # grasp, transport, align, insert, release
NEAR_MM = 10.0


def trial_row(trial: dict) -> dict:
    """Approach figures of one trial record of results.json."""
    path = np.asarray(trial["tcp_path"], dtype=float)  # (T, 4): x, y, z, width in mm
    peg = np.asarray(trial["scenario"]["peg_xy"], dtype=float) * 1000.0
    gaps = np.linalg.norm(path[:, :2] - peg, axis=1)  # the peg's start; it moves once held
    return {
        "closest": float(gaps.min()),
        "lowest": float(path[:, 2].min()),
        "phase": PHASES.index(trial["phase"]) if trial["phase"] in PHASES else 0,
        "failure": trial["failure_mode"] or ("success" if trial["success"] else "timeout"),
    }


def summary(results_dir: Path) -> dict:
    """The row of one evaluation directory."""
    path = results_dir / "results.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no results.json (expected a `gelfusion eval` output directory)")
    results = json.loads(path.read_text())
    if results.get("task") not in (None, "insertion"):
        raise SystemExit(f"{path}: task {results.get('task')!r}, expected 'insertion'")
    rows = [trial_row(t) for t in results["per_trial"]]
    return {
        "dir": str(results_dir),
        "trials": len(rows),
        "success": sum(r["failure"] == "success" for r in rows),
        "closest_mm": float(np.median([r["closest"] for r in rows])),
        "near": sum(r["closest"] < NEAR_MM for r in rows),
        "lowest_mm": float(np.median([r["lowest"] for r in rows])),
        "transport": sum(r["phase"] >= PHASES.index("transport") for r in rows),
        "align": sum(r["phase"] >= PHASES.index("align") for r in rows),
        "failures": dict(Counter(r["failure"] for r in rows if r["failure"] != "success")),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dirs", nargs="+", type=Path, help="gelfusion eval output directories")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(argv)
    rows = [summary(d) for d in args.dirs]
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print("| eval | success | closest | within 10 mm | lowest TCP | transport / align | failures |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        fails = ", ".join(f"{n} {k}" for k, n in sorted(r["failures"].items()))
        print(
            f"| {r['dir']} | {r['success']}/{r['trials']} | {r['closest_mm']:.0f} mm | "
            f"{r['near']}/{r['trials']} | {r['lowest_mm']:.0f} mm | "
            f"{r['transport']} / {r['align']} | {fails} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
