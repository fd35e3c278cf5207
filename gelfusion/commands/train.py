"""`gelfusion train`: train a preset on an episode store (one CPU, one GPU or several with DDP)."""

from __future__ import annotations

import argparse
import os

from gelfusion.commands._args import positive_int

EPILOG = """\
examples:
  gelfusion train --preset gelfusion --size small --data wipe.zarr --out runs/wipe --epochs 50
  gelfusion train --preset vision_only --data wipe.zarr --out runs/dp --steps 2000 train.lr=1e-4
  gelfusion train --preset gelfusion --task chip_pick --data chip.zarr --out runs/chip
  gelfusion train --out runs/wipe --resume           # continue from runs/wipe/checkpoints/latest
  torchrun --nproc_per_node 2 -m gelfusion train --preset gelfusion --data wipe.zarr --out runs/ddp
  accelerate launch --multi_gpu --num_processes 2 -m gelfusion train ...   (GPUs, or CPUs + gloo)

--batch-size is the batch over all processes (it must divide by their number). An existing run
directory is refused unless --resume (continue it, same config) or --overwrite (delete its
config, checkpoints, logs and exported policy, then start again). Progress goes to
RUN_DIR/tb (TensorBoard; train.log_backend=wandb for wandb) and RUN_DIR/metrics.jsonl; the EMA
policy is exported to RUN_DIR/policy (GelFusionPolicy.from_pretrained(RUN_DIR/policy)).
Checkpoints: RUN_DIR/checkpoints/latest every train.checkpoint_every epochs (and every
train.checkpoint_every_steps steps when set), at the end, and `best` by EMA validation loss.
A kill at any moment + --resume gives the same weights as an uninterrupted run.
Note: `accelerate launch --cpu --num_processes 2` starts ONE process (accelerate needs MPI for
that); on CPUs use torchrun or `accelerate launch --multi_gpu` as above.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument(
        "--preset",
        default=None,
        help="variant name, e.g. gelfusion, vision_only, no_dynamic (default: "
        "gelfusion, or RUN_DIR/config.yaml with --resume)",
    )
    parser.add_argument(
        "--size",
        default="small",
        choices=("small", "paper"),
        help="network size (default: small, trains on a CPU)",
    )
    parser.add_argument(
        "--task",
        default=None,
        help="merge the task's recipe (gelfusion/presets/tasks/TASK_SIZE.yaml, where one exists: "
        "what `gelfusion ablate --task TASK` trains with) under the preset",
    )
    parser.add_argument(
        "--data",
        default=None,
        metavar="STORE",
        help="episode store (zarr directory or .zip); with --resume defaults to "
        "the store in RUN_DIR/config.yaml",
    )
    parser.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory")
    length = parser.add_mutually_exclusive_group()
    length.add_argument(
        "--epochs",
        type=positive_int,
        default=None,
        help="passes over the training set (default: the preset's, 50)",
    )
    length.add_argument(
        "--steps", type=positive_int, default=None, help="optimizer steps (instead of epochs)"
    )
    parser.add_argument(
        "--batch-size", type=positive_int, default=None, help="batch over all processes"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue from RUN_DIR/checkpoints/latest (bit-identical on CPU)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the run already in RUN_DIR"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="field=value",
        help="config overrides, after the flags: train.lr=1e-4 policy.unet.down_dims=[32,64]",
    )


def resolve_config(args: argparse.Namespace):
    """The experiment config from the preset (or the run's config.yaml) plus the flags."""
    from pathlib import Path

    from gelfusion.config import DEFAULT_SIZE, load_config, load_preset
    from gelfusion.errors import ConfigError

    overrides = list(args.overrides)
    if args.epochs is not None:
        overrides += [f"train.epochs={args.epochs}", "train.max_steps=null"]
    if args.steps is not None:
        overrides.append(f"train.max_steps={args.steps}")
    if args.batch_size is not None:
        overrides.append(f"train.batch_size={args.batch_size}")
    saved = Path(args.out) / "config.yaml"
    if args.resume and args.preset is None and saved.is_file():
        cfg = load_config(saved, overrides)
    else:
        cfg = load_preset(
            args.preset or "gelfusion", args.size or DEFAULT_SIZE, overrides, task=args.task
        )
    if args.data is not None:
        cfg.data.store = str(Path(args.data).resolve())
    if not cfg.data.store:
        raise ConfigError("--data STORE is required (the episode store to train on)")
    return cfg


def run(args: argparse.Namespace) -> int:
    import logging

    from gelfusion.errors import ConfigError

    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    main_process = int(os.environ.get("RANK", "0")) == 0
    logging.basicConfig(
        level=logging.INFO if main_process else logging.WARNING, format="%(message)s"
    )
    for noisy in ("accelerate", "torch", "PIL", "matplotlib", "urllib3", "timm"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    cfg = resolve_config(args)

    from gelfusion.train import train

    result = train(
        cfg,
        cfg.data.store,
        args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    if main_process:
        fmt = lambda v: "n/a" if v is None else f"{v:.5f}"  # noqa: E731
        print(
            f"trained {result.step} steps ({result.epoch} epochs): train loss "
            f"{fmt(result.train_loss)}, EMA val loss {fmt(result.val_loss)} (best "
            f"{fmt(result.best_val_loss)}); policy: {result.policy_dir}"
        )
    return 0
