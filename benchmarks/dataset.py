"""Samples per second of the training DataLoader for the `small` preset's sizes.

A generated store (default 50 episodes x ~100 frames, wrist 96 px, tactile 64 px) is loaded by a
SequenceDataset (T_o = 2, decoded-frame cache) and drained by a DataLoader (batch 64, 2 workers)
with augmentation on (train) and off (val). The trainer consumes ~150-300 samples/s on this
machine kind, so the loader must stay above that. Prints a table and the machine.

    .venv/bin/python benchmarks/dataset.py [--episodes 50] [--stored-camera 96] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from gelfusion.data.dataset import SequenceDataset
from gelfusion.data.synthetic import make_synthetic_store
from gelfusion.schema import CAMERA, GEL_LEFT, GEL_RIGHT

TRAINER_RATE = (150, 300)  # samples/s the trainer consumes (DESIGN.md, small preset)


def drain(loader: DataLoader, n_batches: int) -> float:
    """Samples/s over n_batches (across epochs if needed), after a first batch (worker start-up)."""
    it = iter(loader)
    next(it)
    t0, n, done = time.perf_counter(), 0, 0
    while done < n_batches:
        for batch in it:
            n += batch["action"].shape[0]
            done += 1
            if done == n_batches:
                break
        it = iter(loader)
    return n / (time.perf_counter() - t0)


def cpu_ms_per_sample(ds, n: int = 300) -> float:
    """CPU time of one sample in this process on one thread: independent of other users' load."""
    torch.set_num_threads(1)
    ds[0]
    t0 = time.process_time()
    for i in range(n):
        ds[(i * 7919) % len(ds)]
    return (time.process_time() - t0) / n * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument(
        "--stored-camera", type=int, default=96, help="stored wrist px (224: resize on load)"
    )
    p.add_argument("--stored-tactile", type=int, default=64)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--batches", type=int, default=40)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()

    sizes = {CAMERA: (96, 96), GEL_LEFT: (64, 64), GEL_RIGHT: (64, 64)}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.zarr"
        t0 = time.perf_counter()
        make_synthetic_store(
            path,
            args.episodes,
            (90, 111),
            camera_size=(args.stored_camera,) * 2,
            tactile_size=(args.stored_tactile,) * 2,
        ).close()
        t_write = time.perf_counter() - t0
        t0 = time.perf_counter()
        train = SequenceDataset(path, sizes, n_obs_steps=2, val_ratio=0.1, seed=0)
        t_load = time.perf_counter() - t0
        val = train.get_validation_dataset()
        rows = []
        for name, ds in [("train (augment)", train), ("val (no augment)", val)]:
            loader = DataLoader(
                ds,
                batch_size=args.batch_size,
                shuffle=True,
                num_workers=args.workers,
                persistent_workers=args.workers > 0,
                drop_last=False,
            )
            rates = [drain(loader, args.batches) for _ in range(args.repeats)]
            cpu_ms = cpu_ms_per_sample(ds)
            rows.append((name, len(ds), statistics.median(rates), min(rates), max(rates), cpu_ms))

    from gelfusion.machine import describe

    frames = sum(len(e) for e in [train.current, val.current])
    print(f"machine: {describe()}, load avg {', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print(
        f"store: {args.episodes} episodes, {frames} frames, wrist {args.stored_camera} px, "
        f"tactile {args.stored_tactile} px stored; written in {t_write:.1f} s; "
        f"dataset (decode + resize + cache) {t_load:.1f} s"
    )
    print(
        f"loader: batch {args.batch_size}, {args.workers} workers, T_o=2, wrist 96 px, "
        f"tactile 64 px; median of {args.repeats} runs"
    )
    print(
        f"\n| split | samples | loader samples/s (median) | min | max | CPU ms/sample | "
        f"samples/s per free core | loader vs trainer {TRAINER_RATE[1]}/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, n, med, lo, hi, cpu_ms in rows:
        print(
            f"| {name} | {n} | {med:.0f} | {lo:.0f} | {hi:.0f} | {cpu_ms:.2f} | "
            f"{1000 / cpu_ms:.0f} | {med / TRAINER_RATE[1]:.1f}x |"
        )
    print("\n(loader rates are wall-clock on a shared machine: see the load average above)")


if __name__ == "__main__":
    main()
