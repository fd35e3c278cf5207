"""`gelfusion eval`: roll a trained policy (or the expert) out on a task's test scenarios."""

from __future__ import annotations

import argparse
from pathlib import Path

from gelfusion.commands._args import (
    EVAL_ACTION_STEPS,
    add_sim_size,
    non_negative_float,
    non_negative_int,
    output_path,
    policy_and_size,
    positive_int,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", help="exported policy directory (RUN_DIR/policy)")
    p.add_argument("--task", required=True, help="wipe | insertion | chip_pick")
    p.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="number of trials (default: the whole test set: 20 per task)",
    )
    p.add_argument(
        "--scenarios",
        default="test",
        choices=["test", "train", "val"],
        help="the documented test set (default), or the scenarios of the episodes the policy was "
        "trained on (train) or held out from (val): the over-fit check",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="STORE",
        help="the store whose episodes --scenarios train|val replays (default: the policy's "
        "training store; without it, and with an expert, train is a fresh training-distribution "
        "plan)",
    )
    p.add_argument(
        "--out",
        default=None,
        type=output_path,
        help="output directory (default: POLICY/../eval/TASK)",
    )
    p.add_argument(
        "--video",
        default=None,
        type=output_path,
        metavar="DIR",
        help="write one mp4 per trial here",
    )
    p.add_argument("--workers", type=positive_int, default=1, help="parallel rollout processes")
    p.add_argument(
        "--n-action-steps",
        type=positive_int,
        default=None,
        help=f"actions executed per predicted 16-step chunk (receding horizon, UMI: "
        f"{EVAL_ACTION_STEPS}; 1 with --temporal-ensemble)",
    )
    p.add_argument(
        "--temporal-ensemble",
        type=non_negative_float,
        default=None,
        metavar="DECAY",
        help="ACT's temporal ensembling: predict a chunk every step and execute the mean of "
        "the overlapping chunks' actions, weights exp(-DECAY * k), oldest first (0: equal)",
    )
    p.add_argument(
        "--samples",
        type=positive_int,
        default=1,
        metavar="K",
        help="chunks drawn per prediction; the one nearest the others and the previous chunk's "
        "remaining plan is executed (bidirectional decoding; default 1: the single draw)",
    )
    p.add_argument(
        "--inference-steps",
        type=positive_int,
        default=None,
        help="DDIM steps (default: the policy's)",
    )
    p.add_argument(
        "--agent",
        default="policy",
        choices=["policy", "expert", "expert_vision", "hold"],
        help="what to evaluate: the policy, the scripted expert (privileged or "
        "vision-estimated contact) or a policy that never moves",
    )
    add_sim_size(p)
    p.add_argument(
        "--seed", type=non_negative_int, default=0, help="seed of the policy's diffusion noise"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from gelfusion.errors import ConfigError
    from gelfusion.eval import AgentSpec, evaluate, format_table
    from gelfusion.sim.tasks import get_task

    get_task(args.task)
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: expected >= 1")
    n_action_steps = args.n_action_steps
    if args.temporal_ensemble is not None:
        if n_action_steps not in (None, 1):
            raise ConfigError(
                f"--n-action-steps {n_action_steps} with --temporal-ensemble: an ensemble "
                "executes one action per prediction (leave --n-action-steps out)"
            )
        n_action_steps = 1
        if args.samples != 1:
            raise ConfigError(
                f"--samples {args.samples} with --temporal-ensemble: the ensemble averages every "
                "chunk it predicts, there is none to choose (leave --samples out)"
            )
    policy, size = policy_and_size(args)
    store, split = scenario_store(args, policy)
    spec = AgentSpec(
        kind=args.agent,
        policy=policy,
        n_action_steps=n_action_steps or EVAL_ACTION_STEPS,
        temporal_ensemble=args.temporal_ensemble,
        samples=args.samples,
        num_inference_steps=args.inference_steps,
        seed=args.seed,
    )
    if policy is not None:
        default_out = Path(policy).parent / "eval" / args.task
    else:
        default_out = Path("runs") / f"eval_{args.agent}" / args.task
    out = Path(args.out) if args.out else default_out
    results = evaluate(
        args.task,
        spec,
        out,
        size=size,
        scenarios=args.scenarios,
        trials=args.trials,
        video_dir=args.video,
        workers=args.workers,
        progress=not args.no_progress,
        store=store,
        split=split,
    )
    print(format_table(results))
    print(
        f"results: {out / 'results.json'}  plot: {out / 'attention.png'}"
        + (f"  videos: {args.video}" if args.video else "")
    )
    return 0


def scenario_store(args, policy: str | None) -> tuple[str | None, tuple[float, int] | None]:
    """(the store whose episodes `--scenarios train|val` replays, the policy's (val_ratio, seed)
    split where that store is the one it was trained on): `--data`, else the policy's store."""
    from gelfusion.errors import ConfigError
    from gelfusion.eval import exported_config

    if args.scenarios == "test":
        if args.data:
            raise ConfigError("--data: only with --scenarios train or val (the test set is fixed)")
        return None, None
    data = exported_config(policy).data if policy else None
    trained_on = Path(data.store).resolve() if data and data.store else None
    if args.data:
        store = Path(args.data).resolve()
        if not store.exists():
            raise ConfigError(f"--data {args.data}: no such store")
    elif trained_on is not None:
        store = trained_on
        if not store.exists():
            raise ConfigError(
                f"--scenarios {args.scenarios}: the policy's training store {store} is not there;"
                " pass --data STORE"
            )
    elif policy is not None:
        raise ConfigError(
            f"--scenarios {args.scenarios}: the policy records no training store; pass --data STORE"
        )
    else:
        return None, None  # an expert: a fresh plan of the training distribution
    split = (data.val_ratio, data.seed) if store == trained_on else None
    return str(store), split
