"""`gelfusion demo`: the whole pipeline on the built-in default, in minutes on a CPU.

Collects a few expert demonstrations of the simulated wiping task, pretrains the small wrist and
GelSight encoders on privileged simulation labels (`gelfusion pretrain`), trains the GelFusion
head on them (frozen, cached features), evaluates it on a few test scenarios and says where the
report, plot and video went. Every stage resumes. `gelfusion ablate` runs the study.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from gelfusion.commands._args import EVAL_ACTION_STEPS, output_path, positive_int

# Actions executed per predicted chunk. The demo's own policy (defaults, 20 wipe test trials, one
# measurement each): 11/20 executing 6 (UMI's receding horizon, `gelfusion eval`'s default), 19/20
# executing 4, 18/20 executing 3. Six open-loop actions (0.6 s) carry the felt past the band at
# first contact (all 9 failures at 6 were overpressure, within 23 control steps of the start).
DEMO_ACTION_STEPS = 4

# Tiny network for the test suite (`--tiny`): same structure, a fraction of the compute.
TINY_OVERRIDES = [
    "policy.camera_shape=[32,32]",
    "policy.tactile_shape=[32,32]",
    "policy.vision.embed_dim=32",
    "policy.vision.depth=1",
    "policy.vision.num_heads=2",
    "policy.vision.patch_size=8",
    "policy.tactile.resnet_width=8",
    "policy.tactile.pool_head_dim=8",
    "policy.unet.down_dims=[16,32]",
    "policy.unet.step_embed_dim=16",
    "policy.unet.n_groups=4",
    "policy.diffusion.num_inference_steps=4",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="wipe", help="simulated task (default: wipe)")
    p.add_argument(
        "--out",
        default="demo_output",
        type=output_path,
        help="output directory (default: ./demo_output)",
    )
    p.add_argument(
        "--episodes", type=positive_int, default=50, help="expert demonstrations to collect"
    )
    p.add_argument(
        "--steps",
        type=positive_int,
        default=1540,
        help="training steps (the small preset's batch of 16; 1540 = 4 epochs of 50 wipe demos)",
    )
    p.add_argument(
        "--pretrain-episodes",
        type=positive_int,
        default=30,
        help="noisy expert episodes for the encoder pretraining (default 30)",
    )
    p.add_argument(
        "--pretrain-epochs", type=positive_int, default=3, help="epochs of the pretraining"
    )
    p.add_argument("--trials", type=positive_int, default=3, help="test scenarios to evaluate")
    p.add_argument(
        "--n-action-steps",
        type=positive_int,
        default=DEMO_ACTION_STEPS,
        help=f"actions executed per predicted chunk (default {DEMO_ACTION_STEPS}; "
        f"`gelfusion eval` defaults to UMI's {EVAL_ACTION_STEPS})",
    )
    p.add_argument(
        "--tiny", action="store_true", help="a tiny network (for tests; seconds, not minutes)"
    )
    p.add_argument("--no-video", action="store_true", help="skip the evaluation videos")


def run(args) -> int:
    from gelfusion.collect import collect
    from gelfusion.config import DEFAULT_SIZE, load_preset
    from gelfusion.eval import AgentSpec, evaluate, format_table
    from gelfusion.pretrain import PretrainConfig, pretrain
    from gelfusion.train import train

    out = Path(args.out)
    store, run_dir = out / f"{args.task}_demos.zarr", out / "run"
    encoders = out / "encoders.safetensors"
    workers = max(1, min(2, os.cpu_count() or 1))
    tiny = TINY_OVERRIDES if args.tiny else []
    t0 = stage_start = time.time()
    stages: list[tuple[str, float]] = []

    def stage_done(name: str) -> None:
        nonlocal stage_start
        now = time.time()
        stages.append((name, (now - stage_start) / 60))
        print(f"      {name}: {stages[-1][1]:.1f} min")
        stage_start = now

    print(f"[1/4] collecting {args.episodes} expert demonstrations of '{args.task}' -> {store}")
    collect(args.task, store, args.episodes, seed=0, size=DEFAULT_SIZE, workers=workers)
    stage_done("collection")
    print(f"[2/4] pretraining the wrist and GelSight encoders -> {encoders}")
    if not encoders.is_file():  # written atomically: a file that exists is whole
        pretrain(
            PretrainConfig(
                task=args.task,
                size=DEFAULT_SIZE,
                overrides=list(tiny),
                episodes=args.pretrain_episodes,
                epochs=args.pretrain_epochs,
                workers=workers,
            ),
            encoders,
        )
    stage_done("pretraining")
    overrides = [
        f"policy.encoders={encoders.resolve()}",
        "policy.freeze_encoders=true",
        f"train.max_steps={args.steps}",
        "train.warmup_steps=50",
        "train.checkpoint_every_steps=100",
        # validate once, at the end: each pass denoises 256 windows (about 20 s on 2 cores)
        f"train.val_every={args.steps}",
        *tiny,
    ]
    cfg = load_preset("gelfusion", DEFAULT_SIZE, overrides)
    cfg.data.store = str(store.resolve())
    resume = (run_dir / "checkpoints" / "latest").exists()
    print(f"[3/4] training the GelFusion head for {args.steps} steps on them -> {run_dir}")
    if not (run_dir / "policy" / "config.json").is_file() or resume:
        train(cfg, store, run_dir, resume=resume, overwrite=not resume and run_dir.exists())
    stage_done("head training")
    print(f"[4/4] evaluating on {args.trials} test scenarios")
    video = None if args.no_video else out / "videos"
    res = evaluate(
        args.task,
        AgentSpec(policy=str((run_dir / "policy").resolve()), n_action_steps=args.n_action_steps),
        out / "eval",
        size=cfg.size,
        trials=args.trials,
        video_dir=video,
    )
    stage_done("evaluation")
    print(format_table(res))
    breakdown = ", ".join(f"{name} {minutes:.1f}" for name, minutes in stages)
    print(f"\ndone in {(time.time() - t0) / 60:.1f} min ({breakdown})")
    print(f"  report: {out / 'eval' / 'results.json'}")
    print(f"  plot:   {out / 'eval' / 'attention.png'}")
    if video:
        print(f"  videos: {video}/")
    print(
        f"  policy: {run_dir / 'policy'}  (gelfusion eval --policy {run_dir / 'policy'} --task {args.task})"
    )
    print(
        "note: a short demo on a handful of demonstrations, not the paper's result; run\n"
        f"      `gelfusion ablate --task {args.task}` for the ablation study (hours on a CPU)."
    )
    return 0
