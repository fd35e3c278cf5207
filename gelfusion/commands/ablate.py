"""`gelfusion ablate`: the paper's ablation study on a simulated task (resumable)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from gelfusion.commands._args import (
    EVAL_ACTION_STEPS,
    add_demonstration_options,
    demonstration_options,
    non_negative_int,
    output_path,
    positive_int,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task",
        required=True,
        help="wipe | insertion | chip_pick | all (the three in turn; --work and --out are then "
        "parent folders: WORK/TASK_SIZE, OUT/TASK)",
    )
    p.add_argument("--size", default="small", choices=["small", "paper"], help="network/image size")
    p.add_argument(
        "--variants",
        nargs="+",
        default=None,
        help="presets to compare (default: the paper's six; insertion adds "
        "tactile_resnet34 and tactile_vit)",
    )
    p.add_argument(
        "--demos", type=positive_int, default=50, help="expert demonstrations to collect/reuse"
    )
    add_demonstration_options(p)
    p.add_argument("--seeds", type=positive_int, default=1, help="training seeds per variant")
    p.add_argument(
        "--trials", type=positive_int, default=None, help="evaluation trials (default: the paper's)"
    )
    p.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        help="training steps per variant (default: preset)",
    )
    p.add_argument(
        "--work",
        default=None,
        type=output_path,
        help="store and runs (default: runs/ablate/TASK_SIZE)",
    )
    p.add_argument(
        "--out", default=None, type=output_path, help="report directory (default: results/TASK)"
    )
    p.add_argument(
        "--workers", type=positive_int, default=1, help="processes for collection and rollouts"
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=1,
        help="runs trained and evaluated at once, one torch thread each (default 1; on a "
        "2-core machine 2 halves the study's wall time)",
    )
    p.add_argument(
        "--encoders",
        default="pretrained",
        choices=["pretrained", "preset"],
        help="pretrained: pretrain the wrist and GelSight encoders once on privileged simulation "
        "labels (`gelfusion pretrain`) and train every variant's head on them, frozen "
        "(default); preset: each variant as its preset says (from scratch at the small size)",
    )
    p.add_argument(
        "--pretrain-episodes",
        type=positive_int,
        default=None,
        help="episodes for the pretraining (default: the task recipe's, else gelfusion pretrain's)",
    )
    p.add_argument(
        "--pretrain-epochs",
        type=positive_int,
        default=None,
        help="epochs of the pretraining (default: the task recipe's, else gelfusion pretrain's)",
    )
    p.add_argument(
        "--n-action-steps",
        type=positive_int,
        default=EVAL_ACTION_STEPS,
        help=f"actions executed per predicted chunk in the evaluations (default "
        f"{EVAL_ACTION_STEPS}, as `gelfusion eval`); a finished run is evaluated again at a new "
        "value, into RUN/eval_n<N>",
    )
    p.add_argument(
        "--train-trials",
        type=non_negative_int,
        default=5,
        metavar="N",
        help="the over-fit check: also roll each policy out on N of its own training episodes' "
        "scenarios, reported beside its test success (default 5; 0: off)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "overrides", nargs="*", metavar="field=value", help="config overrides for every variant"
    )


def run(args) -> int:
    from gelfusion.ablation import ablate
    from gelfusion.sim.contract import TASKS

    # `--variants a b x.y=z`: argparse gives trailing overrides to --variants; a name has no '='.
    names = [v for v in args.variants or [] if "=" not in v]
    overrides = [v for v in args.variants or [] if "=" in v] + list(args.overrides)
    if args.steps is not None:
        overrides.append(f"train.max_steps={args.steps}")
    tasks = list(TASKS) if args.task == "all" else [args.task]
    for task in tasks:
        work, out = args.work, args.out
        if len(tasks) > 1:  # one folder per task under the given parents
            work = Path(work) / f"{task}_{args.size}" if work else None
            out = Path(out) / task if out else None
        rows = ablate(
            task,
            args.size,
            tuple(names) or None,
            demos=args.demos,
            seeds=args.seeds,
            work_dir=work,
            out_dir=out,
            overrides=overrides,
            trials=args.trials,
            workers=args.workers,
            progress=not args.no_progress,
            encoders=args.encoders,
            n_action_steps=args.n_action_steps,
            jobs=args.jobs,
            pretrain_episodes=args.pretrain_episodes,  # None: the task recipe's, else the default
            pretrain_epochs=args.pretrain_epochs,
            demo_options=demonstration_options(args),
            train_trials=args.train_trials,
            command="gelfusion " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
        )
        width = max(len(r["variant"]) for r in rows)
        print(f"{task}:")
        print(f"{'variant':<{width}}  success  failure modes")
        for r in rows:
            modes = ", ".join(f"{m} {c}" for m, c in r["failure_modes"].items() if c)
            print(f"{r['variant']:<{width}}  {r['successes']:>2}/{r['trials']:<3}   {modes}")
    return 0
