"""`gelfusion dagger`: a trained policy's rollouts, taken over by the expert where it goes wrong.

The expert's part of each taken-over rollout is appended to a store (a copy of `--base`, the
demonstrations, when given) to train on again: see `gelfusion.dagger`.
"""

from __future__ import annotations

import argparse

from gelfusion.commands._args import (
    EVAL_ACTION_STEPS,
    add_sim_size,
    non_negative_int,
    output_path,
    policy_and_size,
    positive_int,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", help="exported policy directory (RUN_DIR/policy)")
    p.add_argument("--task", required=True, help="a task with take-over gates: insertion")
    p.add_argument(
        "--slots", type=positive_int, default=50, help="gated rollouts to play (default 50)"
    )
    p.add_argument(
        "--out",
        required=True,
        type=output_path,
        help="episode store: new (a copy of --base when given) or one to resume",
    )
    p.add_argument(
        "--base", default=None, metavar="STORE", help="demonstration store the output starts from"
    )
    p.add_argument(
        "--gates",
        default=None,
        help="comma-separated gates (insertion: grasp, knock, rim, and the opt-in hole, hover; default:"
        " grasp, knock, rim)",
    )
    p.add_argument(
        "--rim-steps",
        type=positive_int,
        default=2,
        help="control steps the peg presses on the box before the rim gate fires (default 2)",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="scenario seed of the training scenarios played (collect's --seed)",
    )
    p.add_argument(
        "--contact-fraction",
        type=float,
        default=None,
        metavar="F",
        help="insertion: share of contact-corrected scenarios (default: the paper's 1/3)",
    )
    p.add_argument(
        "--n-action-steps",
        type=positive_int,
        default=EVAL_ACTION_STEPS,
        help=f"actions the policy executes per predicted chunk (default {EVAL_ACTION_STEPS})",
    )
    p.add_argument(
        "--agent",
        default="policy",
        choices=["policy", "expert_vision"],
        help="who acts before the take-over: the policy, or the expert with vision-estimated"
        " contact (a check of the gates without a trained policy)",
    )
    p.add_argument(
        "--policy-seed", type=non_negative_int, default=0, help="seed of the diffusion noise"
    )
    add_sim_size(p)
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="parallel rollout processes, one torch thread each (default 1)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from gelfusion.dagger import dagger
    from gelfusion.eval import AgentSpec

    policy, size = policy_and_size(args)
    spec = AgentSpec(
        kind=args.agent, policy=policy, n_action_steps=args.n_action_steps, seed=args.policy_seed
    )
    gates = None if args.gates is None else tuple(g.strip() for g in args.gates.split(","))
    s = dagger(
        args.task,
        spec,
        args.out,
        args.slots,
        base=args.base,
        seed=args.seed,
        size=size,
        gates=gates,
        rim_steps=args.rim_steps,
        contact_fraction=args.contact_fraction,
        workers=args.workers,
        progress=not args.no_progress,
    )
    print(
        f"{s['store']}: {s['episodes']} episodes; {s['slots']} slots played from slot "
        f"{s['resumed_at']} ({s['seconds']:.1f} s), {s['frames']} expert frames added"
    )
    print(f"{'gate':<8} {'outcome':<32} {'slots':>6}")
    for (gate, result), n in sorted(
        s["outcomes"].items(), key=lambda kv: (str(kv[0][0]), kv[0][1])
    ):
        print(f"{gate or '-':<8} {result:<32} {n:>6}")
    return 0
