"""A scene variant run in one process: the helpers shared by `hole_colours.py` and `wrist_tilt.py`.

Both change how every insertion scene of this process is built or mounted and then run a
`gelfusion` command in it; its simulation workers would be fresh interpreters without the change,
so those commands run on one worker. `expert_frames` and `save_rows` make the side-by-side wrist
frames of their `show`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FORWARDED = ("collect", "pretrain", "train", "eval", "dagger")
SIMULATING = ("collect", "pretrain", "eval", "dagger")  # the commands with simulation workers


def one_worker(argv: list[str], installed: str) -> list[str]:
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
