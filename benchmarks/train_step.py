"""Training-step speed and memory: the Trainer's step vs a plain reference step, fp32 vs bf16.

    python benchmarks/train_step.py                       # small preset, batch 16, + paper at batch 2
    python benchmarks/train_step.py --sizes small --batch-size 64 --steps 10
    python benchmarks/train_step.py --sizes small --precisions no --recipes e2e frozen

Recipes: `e2e` trains the encoders with the head (the paper's recipe, random init at the small
size); `vit_e2e` is the same with the small 4-block ViT wrist encoder instead of the ResNet (the
small preset's wrist before the ResNet); `frozen` loads a `gelfusion pretrain` encoder file (`policy.encoders`, here one written from
random weights: the speed does not depend on their values) with `policy.freeze_encoders=true`, so
the Trainer caches per-frame features once and a step trains only the fusion and the UNet.

The reference step is the same network and optimizer with nothing else: autocast, compute_loss,
backward, AdamW. The Trainer step adds what `gelfusion train` does per step (accelerate's model
wrapper and autocast, LR schedule, EMA update), so the difference is the trainer's overhead. Data
loading is excluded (one batch, reused). Each configuration runs in its own process, so the peak
resident memory (CPU) or the peak allocated GPU memory belongs to that configuration alone.
Timings are medians over the measured steps; on a shared machine they are noisy (see load).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

IMAGE_SIZES = {"small": ((96, 96), (64, 64)), "paper": ((224, 224), (224, 224))}


def child(
    size: str, precision: str, mode: str, batch: int, steps: int, warmup: int, recipe: str = "e2e"
) -> dict:
    """Build one configuration, time `steps` training steps after `warmup`, report as a dict."""
    import torch

    from gelfusion.config import load_preset
    from gelfusion.data.synthetic import make_synthetic_store

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", torch.get_num_threads())))

    tmp = Path(tempfile.mkdtemp(prefix="train_step_"))
    camera, tactile = IMAGE_SIZES[size]
    n_episodes = max(2, -(-batch // 20) + 1)
    make_synthetic_store(
        tmp / "store.zarr",
        n_episodes=n_episodes,
        episode_length=20,
        camera_size=camera,
        tactile_size=tactile,
    ).close()
    recipe_overrides = ["policy.vision.backbone=vit"] if recipe == "vit_e2e" else []
    if recipe == "frozen":
        from gelfusion.models.encoder_file import save_encoders
        from gelfusion.models.policy import GelFusionPolicy

        base = load_preset("gelfusion", size, ["policy.vision.pretrained=false"]).policy
        random_policy = GelFusionPolicy(base)
        save_encoders(
            tmp / "encoders.safetensors",
            random_policy.vision,
            random_policy.tactile_left.frames,
            base,
        )
        recipe_overrides = [
            f"policy.encoders={tmp / 'encoders.safetensors'}",
            "policy.freeze_encoders=true",
        ]
    cfg = load_preset(
        "gelfusion",
        size,
        [
            *recipe_overrides,
            f"train.mixed_precision='{precision}'",  # quoted: YAML reads no as false
            f"train.batch_size={batch}",
            "train.warmup_steps=0",
            "data.val_ratio=0.0",
            "data.cache_images=true",
            "policy.vision.pretrained=false",
        ],
    )
    cuda = torch.cuda.is_available()
    device = torch.device("cuda" if cuda else "cpu")
    if mode == "trainer":
        from gelfusion.train import Trainer

        trainer = Trainer(cfg, tmp / "store.zarr", tmp / "run", progress=False)
        batch_data = trainer._to_device(next(iter(trainer.loader)))
        params = sum(p.numel() for p in trainer.policy.parameters() if p.requires_grad)

        def step():
            trainer.threads.step()  # as Trainer.fit does: the thread governor, when enabled
            trainer.train_step(batch_data)

        def endless():
            while True:
                yield from trainer.loader

        batches = endless()

        def load():  # what the loader adds per step (sampling, transforms, collation)
            return trainer._to_device(next(batches))
    else:
        from gelfusion.models.policy import GelFusionPolicy
        from gelfusion.training.setup import build_datasets

        train_ds, _ = build_datasets(cfg, tmp / "store.zarr")
        torch.manual_seed(0)
        policy = GelFusionPolicy(cfg.policy).to(device)
        policy.fit_normalizer(train_ds.get_lowdim_batch())
        t = cfg.train
        optimizer = torch.optim.AdamW(
            policy.parameter_groups(t.lr, t.vision_lr, t.weight_decay),
            lr=t.lr,
            betas=t.betas,
            eps=t.eps,
        )
        loader = torch.utils.data.DataLoader(train_ds, batch_size=batch, shuffle=True)
        from accelerate.utils import send_to_device

        batch_data = send_to_device(next(iter(loader)), device)
        params = sum(p.numel() for p in policy.parameters() if p.requires_grad)
        load = None
        bf16 = precision == "bf16"

        def step():
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                loss, _ = policy.compute_loss(batch_data)
            loss.backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)

    times, cpu_times = [], []
    for i in range(warmup + steps):
        if i == warmup and cuda:
            torch.cuda.reset_peak_memory_stats()
        tic, cpu_tic = time.perf_counter(), time.process_time()
        step()
        if cuda:
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - tic)
            cpu_times.append(time.process_time() - cpu_tic)  # core-seconds, all threads
    median = statistics.median(times)
    load_times = []
    if load is not None:
        for _ in range(steps):
            tic = time.perf_counter()
            load()
            load_times.append(time.perf_counter() - tic)
    peak_mb = (
        torch.cuda.max_memory_allocated() / 2**20
        if cuda
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    )  # KiB on Linux
    if mode == "trainer":
        trainer.close()  # releases the run directory's lock before it is removed
    shutil.rmtree(tmp, ignore_errors=True)
    return {
        "size": size,
        "precision": precision,
        "mode": mode,
        "batch": batch,
        "params_m": params / 1e6,
        "recipe": recipe,
        "median_s": median,
        "samples_per_s": batch / median,
        "load_s": statistics.median(load_times) if load_times else None,
        "min_s": min(times),
        "cpu_s": statistics.median(cpu_times),
        "peak_mb": peak_mb,
        "memory": "GPU allocated" if cuda else "RSS",
    }


def main() -> int:
    from gelfusion.machine import describe

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", nargs="+", default=["small", "paper"], choices=list(IMAGE_SIZES))
    parser.add_argument("--batch-size", type=int, default=16, help="batch of the small preset")
    parser.add_argument("--paper-batch-size", type=int, default=2, help="batch of the paper preset")
    parser.add_argument("--steps", type=int, default=5, help="measured steps per configuration")
    parser.add_argument("--warmup", type=int, default=1, help="unmeasured steps first")
    parser.add_argument("--precisions", nargs="+", default=["no", "bf16"], choices=["no", "bf16"])
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch/OpenMP threads per run (1: least disturbed by other work; with "
        "more threads than free cores, OpenMP spin-waits inflate every number)",
    )
    parser.add_argument(
        "--recipes",
        nargs="+",
        default=["e2e"],
        choices=["e2e", "vit_e2e", "frozen"],
        help="e2e: encoders trained with the head; vit_e2e: the same with the 4-block ViT wrist "
        "encoder; frozen: pretrained frozen encoders, cached features (module docstring)",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument("--child", nargs=7, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        if os.environ.get("GELFUSION_CONFIGURE_CPU") == "1":  # the `gelfusion` command's policy
            from gelfusion.threads import configure_cpu

            configure_cpu()
        size, precision, mode, batch, steps, warmup, recipe = args.child
        result = child(size, precision, mode, int(batch), int(steps), int(warmup), recipe)
        print("RESULT " + json.dumps(result))
        return 0

    rows = []
    load_before = os.getloadavg()
    for size in args.sizes:
        batch = args.batch_size if size == "small" else args.paper_batch_size
        for precision, recipe, mode in [
            (p, r, m)
            for p in args.precisions
            for r in args.recipes
            for m in ("reference", "trainer")
        ]:
            if recipe == "frozen" and mode == "reference":
                continue  # the reference step has no feature cache: the Trainer's row only
            cmd = [
                sys.executable,
                __file__,
                "--child",
                size,
                precision,
                mode,
                str(batch),
                str(args.steps),
                str(args.warmup),
                recipe,
            ]
            env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
            found = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
            if proc.returncode or not found:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:]
                print(f"{size} {precision} {mode}: failed ({tail})", file=sys.stderr)
                continue
            rows.append(json.loads(found[0][len("RESULT ") :]))
            r = rows[-1]
            print(
                f"  done {size:5s} {precision:4s} {recipe:6s} {mode:9s} "
                f"{r['samples_per_s']:8.1f} samples/s",
                file=sys.stderr,
            )
    print(f"machine: {describe(args.threads)} per run")
    print(
        f"load average before/after: {load_before[0]:.1f} / {os.getloadavg()[0]:.1f} "
        f"(shared machine: medians of {args.steps} steps after {args.warmup} warm-up)"
    )
    print()
    print(
        "| preset | recipe | trained params | batch | precision | step | wall s/step "
        "| samples/s (wall) | + data s/step | samples/s with data | CPU core-s/step | peak memory |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        load = r["load_s"]
        with_data = "-" if load is None else f"{r['batch'] / (r['median_s'] + load):.1f}"
        print(
            f"| gelfusion/{r['size']} | {r['recipe']} | {r['params_m']:.1f} M | {r['batch']} | "
            f"{'fp32' if r['precision'] == 'no' else 'bf16'} | {r['mode']} | {r['median_s']:.3f} | "
            f"{r['samples_per_s']:.1f} | {'-' if load is None else f'{load:.3f}'} | {with_data} | "
            f"{r['cpu_s']:.2f} | {r['peak_mb']:.0f} MB {r['memory']} |"
        )
    overhead = []
    for r in rows:
        ref = [
            x
            for x in rows
            if x["mode"] == "reference"
            and x["size"] == r["size"]
            and x["precision"] == r["precision"]
            and x["recipe"] == r["recipe"]
        ]
        if r["mode"] == "trainer" and ref:
            wall = 100 * (r["median_s"] / ref[0]["median_s"] - 1)
            cpu = 100 * (r["cpu_s"] / ref[0]["cpu_s"] - 1)
            overhead.append(f"{r['size']} {r['precision']}: wall {wall:+.0f}%, CPU {cpu:+.0f}%")
    if overhead:
        print("\ntrainer step time vs reference: " + ", ".join(overhead))
    speedups = []
    for r in rows:
        base = [
            x
            for x in rows
            if x["recipe"] == args.recipes[0]
            and x["mode"] == "trainer"
            and (x["size"], x["precision"]) == (r["size"], r["precision"])
        ]
        if r["recipe"] != args.recipes[0] and r["mode"] == "trainer" and base:
            b = base[0]
            step = r["samples_per_s"] / b["samples_per_s"]
            total = (b["median_s"] + b["load_s"]) / (r["median_s"] + r["load_s"])
            total *= r["batch"] / b["batch"]
            speedups.append(
                f"{r['size']} {r['precision']} {r['recipe']}: {step:.2f}x per step, "
                f"{total:.2f}x with data"
            )
    if speedups:
        print(f"samples/s against the {args.recipes[0]} Trainer step: " + ", ".join(speedups))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
