"""Insertion with the wrist camera turned: any `gelfusion` command run with another camera tilt.

    python benchmarks/wrist_tilt.py --tilt -20 collect --task insertion --episodes 200 --out S.zarr
    python benchmarks/wrist_tilt.py --tilt -20 pretrain --task insertion --episodes 300 --out E.safetensors
    python benchmarks/wrist_tilt.py --tilt -20 train ... / eval ... / dagger ...
    python benchmarks/wrist_tilt.py --tilt -20 show --out results/insertion/wrist_tilt.png

`gripper.xml`'s wrist camera sits 6 cm beside the wrist and looks 20 degrees back toward the
gripper's axis, so that the fingers are in the middle of the image; the gripper's own wrist and
palm then stand in front of a hole on that side while the peg is lifted
(`benchmarks/hole_occlusion.py`). `--tilt DEG` sets every insertion env of this process to that
tilt (`InsertionEnv.wrist_tilt_deg`; negative: away from the gripper's axis); the rest of the
command line is `gelfusion`'s. As in `hole_colours.py` (`scene_variant.py`), simulation workers
would be fresh interpreters with the task's own tilt, so `--workers` is 1 (another value is
refused). `show`
renders the wrist camera at a few of the expert's steps at the task's tilt and at `--tilt`, one
above the other, into one PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from scene_variant import FORWARDED, expert_frames, one_worker, save_rows  # noqa: E402

USAGE = f"usage: wrist_tilt.py --tilt DEG {{{','.join(FORWARDED)},show}} [arguments]"


def show(argv: list[str], tilt: float) -> None:
    """Wrist frames of one expert episode at the task's tilt (above) and at `tilt` (below)."""
    from gelfusion.sim.tasks.insertion import InsertionEnv

    p = argparse.ArgumentParser(prog="wrist_tilt.py --tilt DEG show")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--scenario", type=int, default=13, help="training scenario index")
    p.add_argument("--steps", type=int, nargs="+", default=[0, 30, 38, 46, 54])
    p.add_argument("--camera-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    args = p.parse_args(argv)
    size = tuple(args.camera_size) if args.camera_size else None
    own, rows = InsertionEnv.wrist_tilt_deg, []
    try:
        for t in (own, tilt):
            InsertionEnv.wrist_tilt_deg = t
            rows.append(expert_frames(args.scenario, args.steps, size))
    finally:
        InsertionEnv.wrist_tilt_deg = own
    save_rows(args.out, rows)
    print(
        f"wrote {args.out}: wrist frames at steps {args.steps} of training scenario "
        f"{args.scenario}, the task's mount (above) and tilted {tilt:g} degrees (below)"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 3 or argv[0] != "--tilt" or argv[2] not in (*FORWARDED, "show"):
        raise SystemExit(USAGE)
    try:
        tilt = float(argv[1])
    except ValueError:
        raise SystemExit(f"error: --tilt {argv[1]!r}: expected degrees (a number)") from None
    if not -90.0 < tilt < 90.0:
        raise SystemExit(f"error: --tilt {tilt:g}: expected degrees in (-90, 90)")
    if argv[2] == "show":
        show(argv[3:], tilt)
        return 0
    forwarded = one_worker(argv[2:], f"the wrist tilt of {tilt:g} degrees is set")
    from gelfusion.cli import main as gelfusion
    from gelfusion.sim.tasks.insertion import InsertionEnv

    own = InsertionEnv.wrist_tilt_deg
    InsertionEnv.wrist_tilt_deg = tilt
    try:
        return gelfusion(forwarded)
    finally:
        InsertionEnv.wrist_tilt_deg = own


if __name__ == "__main__":
    sys.exit(main())
