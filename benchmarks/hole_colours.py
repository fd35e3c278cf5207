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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gelfusion.sim.tasks.insertion import scene  # noqa: E402

FORWARDED = ("collect", "pretrain", "train", "eval", "dagger")
SIMULATING = ("collect", "pretrain", "eval", "dagger")  # the commands with simulation workers
_plain_build = scene.build


def coloured(spec) -> None:
    _plain_build(spec, colours=True)


def install() -> None:
    """Build every insertion scene of this process with the holes' cells coloured."""
    scene.build = coloured


def one_worker(argv: list[str], installed: str = "the colours are installed") -> list[str]:
    """`argv` with `--workers 1` (added when absent); another worker count is refused, saying
    what is `installed` in this process only."""
    if argv and argv[0] in SIMULATING:
        if "--workers" not in argv:
            return [*argv, "--workers", "1"]
        i = argv.index("--workers")
        if argv[i + 1 : i + 2] != ["1"]:
            raise SystemExit(
                f"error: --workers {' '.join(argv[i + 1 : i + 2])!r}: {installed} in this "
                "process only; expected --workers 1"
            )
    return argv


def expert_frames(scenario: int, steps: list[int], size: tuple[int, int] | None) -> np.ndarray:
    """The wrist frames at `steps` of the expert on training scenario `scenario`, side by side,
    in the scene this process builds."""
    from gelfusion.sim import make_env
    from gelfusion.sim.tasks import insertion

    env = make_env("insertion", camera_size=size)
    try:
        sc = insertion.train_scenarios(scenario + 1, seed=0)[scenario]
        expert = insertion.Expert(seed=0)
        obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
        expert.reset(env.unwrapped)
        frames = {}
        for t in range(max(steps) + 1):
            if t in steps:
                frames[t] = np.asarray(obs["camera0_rgb"])
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            if terminated or truncated:
                break
    finally:
        env.close()
    return np.concatenate([frames[t] for t in steps if t in frames], axis=1)


def save_rows(out: Path, rows: list[np.ndarray]) -> None:
    """Rows of frames, one above the other, into one PNG."""
    from PIL import Image

    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(out)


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
        argv = one_worker(argv)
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
