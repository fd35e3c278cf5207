"""Insertion with each hole's cell in its own colour: does a target the wrist camera can tell
apart at the small size let the image features place it?

    python benchmarks/hole_colours.py show --out results/insertion/hole_colours.png
    python benchmarks/hole_colours.py collect --task insertion --episodes 200 --out runs/c.zarr ...
    python benchmarks/hole_colours.py pretrain --task insertion --episodes 60 --out runs/c.safetensors
    python benchmarks/hole_colours.py train ... / eval ... / dagger ...   # any `gelfusion` command

At 96 px the 23 mm holes are 3-4 px wide: a circle, a square and a triangle look alike, and the
target is known only from where it lies on the box. `scene.build(spec, colours=True)` paints each
hole's 8 cm cell in a colour of its own (red round, green square, yellow triangle; the peg is
blue), as on a child's shape sorter; contacts and the GelSight depth images are unchanged. Every command after
the subcommand is `gelfusion`'s, run in this process with the colours installed; its simulation
workers would be fresh interpreters without them, so `--workers` is 1 (another value is
refused). `show` renders the wrist camera at a few of the expert's steps plain and coloured,
one above the other, into one PNG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gelfusion.sim.tasks.insertion import scene  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from scene_variant import FORWARDED, expert_frames, one_worker, save_rows  # noqa: E402

_plain_build = scene.build
INSTALLED = "the colours are installed"


def coloured(spec) -> None:
    _plain_build(spec, colours=True)


def install() -> None:
    """Build every insertion scene of this process with the holes' cells coloured."""
    scene.build = coloured


def show(out: Path, scenario: int, steps: list[int], size: tuple[int, int] | None) -> None:
    """Wrist frames at `steps` of the expert on training scenario `scenario`: plain above,
    coloured below."""
    rows = []
    for colours in (False, True):
        scene.build = coloured if colours else _plain_build
        try:
            rows.append(expert_frames(scenario, steps, size))
        finally:
            scene.build = _plain_build
    save_rows(out, rows)
    print(f"wrote {out}: wrist frames at steps {steps} of training scenario {scenario}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in FORWARDED:
        argv = one_worker(argv, INSTALLED)
        install()
        from gelfusion.cli import main as gelfusion

        return gelfusion(argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("show", help="wrist frames plain and coloured, into one PNG")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--scenario", type=int, default=3, help="training scenario index")
    s.add_argument("--steps", type=int, nargs="+", default=[0, 30, 42, 50, 58])
    s.add_argument("--camera-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    args = p.parse_args(argv)
    show(args.out, args.scenario, args.steps, tuple(args.camera_size) if args.camera_size else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
