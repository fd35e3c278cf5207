"""`gelfusion pretrain`: a task's wrist encoder and GelSight trunk, pretrained on privileged labels.

Runs the task's scripted expert with DART-style noise on training scenarios of its own seed,
regresses the simulator's labels (object positions in the TCP frame, contact forces) from single
frames, prints the validation R^2 / RMSE table and writes an encoder file that every variant of
the preset's encoder architecture loads (`policy.encoders=FILE`): see `gelfusion.pretrain`.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from gelfusion.commands._args import (
    add_grasp_options,
    non_negative_int,
    output_path,
    positive_int,
)

EPILOG = """\
examples:
  gelfusion pretrain --task insertion --out encoders_insertion.safetensors
  gelfusion train --preset gelfusion --data insertion.zarr --out runs/ins \\
      policy.encoders=encoders_insertion.safetensors
  gelfusion pretrain --task wipe --preset tactile_vit --out enc_wipe_vit.safetensors

One file fits every preset with the same encoders as --preset (gelfusion, concat_fusion,
self_attention, no_dynamic, long_horizon_*, vision_only); tactile_resnet34 and tactile_vit need
their own. Small size with the defaults takes about 10 minutes on one CPU core.
"""


def metres_up_to(limit: float, zero: str):
    """An argparse type: a length in metres from 0 (`zero`) to `limit`, else one line."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value) or not 0.0 <= value <= limit:
            raise argparse.ArgumentTypeError(f"{value} must be in [0, {limit:g}] m (0: {zero})")
        return value

    return parse


noise_metres = metres_up_to(0.05, "off")  # a noise std
symlog_metres = metres_up_to(1.0, "linear")  # a compander scale


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = EPILOG
    p.add_argument(
        "--task", required=True, choices=["wipe", "insertion", "chip_pick"], help="simulated task"
    )
    p.add_argument(
        "--out", required=True, type=output_path, help="encoder file to write (.safetensors)"
    )
    p.add_argument(
        "--preset", default="gelfusion", help="variant whose encoders to train (default gelfusion)"
    )
    p.add_argument("--size", choices=["small", "paper"], default="small", help="network size")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="noisy expert episodes (default: the task recipe's, else 60)",
    )
    p.add_argument(
        "--epochs",
        type=positive_int,
        default=None,
        help="passes over the frames (default: the task recipe's, else 4)",
    )
    p.add_argument(
        "--batch-size", type=positive_int, default=64, help="frames per step (default 64)"
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="seed of the scenarios (1000 + seed), noise, split and training (default 0)",
    )
    p.add_argument(
        "--workers", type=positive_int, default=1, help="parallel simulation processes (default 1)"
    )
    p.add_argument(
        "--noise",
        type=noise_metres,
        default=None,
        help="std (m) of the DART noise bursts on the executed TCP position (default: the task "
        "recipe's, else 0.003; 0: off)",
    )
    p.add_argument(
        "--noise-phases",
        choices=["all", "free-space"],
        default=None,
        help="where the bursts go: every phase, or only the expert's free-space phases, as "
        "`gelfusion collect --dart-noise` has them, so the episodes run to their end (default: "
        "the task recipe's, else all)",
    )
    p.add_argument(
        "--balance-phases",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="draw the training frames so each of the expert's phases weighs the same (short "
        "phases, such as the descent onto an object, are otherwise a few %% of the frames; "
        "default: the task recipe's, else not)",
    )
    p.add_argument(
        "--label-symlog",
        type=symlog_metres,
        default=0.0,
        help="regress the wrist's position labels as S sign(d) log(1 + |d| / S) with S this many "
        "metres, so a target's last centimetres weigh as much as a far one's decimetres "
        "(default 0: in metres)",
    )
    p.add_argument(
        "--label-phases",
        action="store_true",
        help="ask each wrist label only in the expert phases whose frames can show it (the "
        "task's; insertion: the hole once the peg is carried, the wrist and palm hide it before)",
    )
    add_grasp_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="field=value",
        help="preset overrides, e.g. policy.vision.depth=2 (they become part of the file's shapes)",
    )


def check_writable(out: Path) -> None:
    """Refuse an output the command could not write at the end, before minutes of work."""
    from gelfusion.errors import ConfigError

    if out.is_dir():
        raise ConfigError(f"--out {out}: is a directory; give a file name (.safetensors)")
    try:
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=".probe-"):
            pass
    except OSError as e:
        raise ConfigError(f"--out {out}: cannot write in {out.parent} ({e.strerror})") from None


def run(args) -> int:
    from gelfusion.pretrain import PretrainConfig, format_report, noise_recipe, pretrain, schedule

    check_writable(Path(args.out))
    episodes, epochs = schedule(args.task, args.size, args.episodes, args.epochs)
    cfg = PretrainConfig(
        task=args.task,
        preset=args.preset,
        size=args.size,
        overrides=list(args.overrides),
        episodes=episodes,
        epochs=epochs,
        seed=args.seed,
        workers=args.workers,
        **noise_recipe(
            args.task,
            args.size,
            noise=args.noise,
            noise_phases=args.noise_phases and args.noise_phases.replace("-", "_"),
            balance_phases=args.balance_phases,
        ),
        batch_size=args.batch_size,
        grasp_miss=args.grasp_miss,
        grasp_offset=args.grasp_offset,
        hole_miss=args.hole_miss,
        label_symlog=args.label_symlog,
        label_phases=args.label_phases,
    )
    result = pretrain(cfg, args.out, progress=not args.no_progress)
    r = result.report
    print(format_report(r))
    ep = r["episodes"]
    print(
        f"{args.out}: {ep['train']}+{ep['val']} episodes (train+val, expert success under noise "
        f"{ep['expert_success']:.0%}), {r['frames']['train']}+{r['frames']['val']} frames, "
        f"{r['steps']} steps; {r['collect_seconds']:.0f} s simulation + {r['train_seconds']:.0f} s "
        f"training = {r['seconds']:.0f} s"
    )
    return 0
