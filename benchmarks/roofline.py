"""What bounds predict_action: each stage's time against its FLOPs and the bytes it must read.

For the optimised inference path (frame cache, per-network precision, FiLM split, GEMM convs)
at batch 1, it times the two stages of one call, encoding the observation (only the newest frame
of each stream is new) and one denoising step, and counts their FLOPs (torch's FlopCounterMode)
and weight bytes. The same run measures what this machine can do: a large square GEMM in fp32 and
bf16, and the bandwidth of a large tensor copy. Achieved rate / machine rate says whether a stage
is compute-bound, memory-bound, or (far from both) bound by per-operator overhead.

    .venv/bin/python benchmarks/roofline.py --sizes small paper --threads 2
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="+", default=["small", "paper"], choices=("small", "paper"))
    p.add_argument("--preset", default="gelfusion")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    p.add_argument("--calls", type=int, default=30, help="timed repetitions per stage")
    return p.parse_args()


def median_ms(fn, calls: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def machine_rates(calls: int) -> dict:
    """Measured GEMM rates (GFLOP/s) in fp32 and bf16 and copy bandwidth (GB/s, read + write)."""
    import torch

    n = 2048
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
        ms = median_ms(lambda a=a, b=b: a @ b, max(5, calls // 3))
        out[f"gemm_{name}"] = 2 * n**3 / ms / 1e6
    src = torch.ones(64 * 2**20)  # 256 MiB fp32, far beyond the caches
    dst = torch.empty_like(src)
    ms = median_ms(lambda: dst.copy_(src), max(5, calls // 3))
    out["copy_gbs"] = 2 * src.numel() * 4 / ms / 1e6
    return out


def flops_of(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def weight_bytes(*modules, skip: str | None = None) -> int:
    """Bytes of parameters and float buffers (fast.py keeps GEMM conv weights as buffers)."""
    total = 0
    for m in modules:
        for name, t in [*m.named_parameters(), *m.named_buffers()]:
            if t.is_floating_point() and (skip is None or skip not in name):
                total += t.numel() * t.element_size()
    return total


def stages(size: str, preset: str, calls: int) -> list[dict]:
    import torch

    from gelfusion.commands.bench import build_policy, observation_stream

    policy = build_policy(preset, size, torch.device("cpu")).optimize_for_inference("auto")
    stream = observation_stream(policy.config, torch.device("cpu"))
    policy.reset()
    with torch.no_grad():
        for _ in range(3):  # fill the frame cache; every later call brings one new frame
            policy.encode_observation(next(stream))

        def encode():
            return policy.encode_observation(next(stream))

        cond = encode()[0]
        enc_ms = median_ms(encode, calls)
        enc_flops = flops_of(encode)
        unet = policy.unet
        dtype = next(unet.parameters()).dtype
        sample = torch.randn(1, policy.config.action_horizon, 10, dtype=dtype)
        t = torch.tensor(10)
        parts = policy.film_cache.condition_parts(cond.to(dtype))

        def step():
            return policy.unet_forward(sample, policy.film_cache.films(t, parts))

        step_ms = median_ms(step, calls)
        step_flops = flops_of(step)
        loop_1 = median_ms(lambda: policy.denoise(cond, num_inference_steps=1), calls)
        loop_8 = median_ms(lambda: policy.denoise(cond, num_inference_steps=8), calls)
    encoders = [policy.vision]
    if policy.fusion is not None:
        encoders += [policy.tactile_left, policy.tactile_right, policy.fusion]
    return [
        {
            "size": size,
            "stage": "encode (1 new frame per stream)",
            "ms": enc_ms,
            "gflop": enc_flops / 1e9,
            "weight_mb": weight_bytes(*encoders) / 2**20,
            "precision": policy.inference_precision,
        },
        {
            "size": size,
            "stage": "UNet step (FiLM split)",
            "ms": step_ms,
            "gflop": step_flops / 1e9,
            # per step the convs are read; the FiLM layers' condition part ran once per call
            "weight_mb": weight_bytes(unet, skip=".film.") / 2**20,
            "precision": policy.inference_precision,
        },
        {
            "size": size,
            "stage": "denoising loop, per extra step",
            "ms": (loop_8 - loop_1) / 7,
            "gflop": step_flops / 1e9,
            "weight_mb": weight_bytes(unet, skip=".film.") / 2**20,
            "precision": policy.inference_precision,
        },
    ]


def main() -> int:
    args = parse()
    import torch

    from gelfusion.machine import describe

    if args.threads:
        torch.set_num_threads(args.threads)
    rates = machine_rates(args.calls)
    rows = [r for size in args.sizes for r in stages(size, args.preset, args.calls)]
    print(f"machine: {describe()}, {torch.get_num_threads()} torch threads")
    print(
        f"measured here: GEMM 2048^3 fp32 {rates['gemm_fp32']:.0f} GFLOP/s, "
        f"bf16 {rates['gemm_bf16']:.0f} GFLOP/s; copy {rates['copy_gbs']:.1f} GB/s"
    )
    print(f"precision chosen by the optimised path: {rows[0]['precision']}\n")
    head = (
        "size",
        "stage",
        "ms",
        "GFLOP",
        "GFLOP/s",
        "% bf16 GEMM",
        "weights MB",
        "GB/s",
        "% copy",
    )
    print(" | ".join(head))
    print(" | ".join("---" for _ in head))
    for r in rows:
        gflops = r["gflop"] / (r["ms"] / 1000)
        gbs = r["weight_mb"] * 2**20 / 1e9 / (r["ms"] / 1000)
        print(
            f"{r['size']} | {r['stage']} | {r['ms']:.2f} | {r['gflop']:.3f} | {gflops:.0f} | "
            f"{100 * gflops / rates['gemm_bf16']:.0f}% | {r['weight_mb']:.1f} | {gbs:.1f} | "
            f"{100 * gbs / rates['copy_gbs']:.0f}%"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
