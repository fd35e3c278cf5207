"""`gelfusion bench`: predict_action latency, the reference recipe against the optimised path.

The reference is what public codebases run: every call re-encodes all T_o frames, fp32 eager,
16 DDIM steps (and, with --ddpm, 100 DDPM steps as LeRobot's Diffusion Policy). Both paths get
the same stream of observations (a window sliding one frame per call, as at deployment) and the
same noise; weights are random (latency does not depend on them).
"""

from __future__ import annotations

import argparse
import json
import sys

from gelfusion.commands._args import non_negative_int, positive_int, torch_device

PATHS = ("reference", "reference-ddpm100", "cache-fp32", "optimised", "optimised-8steps",
         "optimised-4steps", "optimised-2steps", "optimised-compiled", "optimised-compiled-8steps",
         "optimised-compiled-4steps", "optimised-compiled-2steps")  # fmt: skip
# 2 DDIM steps kept the x0 small policy's wipe success (8/20 against 7/20 at 16; results/wipe/ddim_steps.md)
DEFAULT_PATHS = ("reference", "cache-fp32", "optimised", "optimised-8steps", "optimised-4steps",
                 "optimised-2steps")  # fmt: skip


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--presets", nargs="+", default=["gelfusion"], help="variant names")
    parser.add_argument(
        "--sizes", nargs="+", default=["small", "paper"], choices=("small", "paper")
    )
    parser.add_argument("--paths", nargs="+", default=list(DEFAULT_PATHS), choices=PATHS,
                        help="reference: fp32, no cache, 16 DDIM; cache-fp32: + frame cache; "
                        "optimised: + per-network precision (bf16 where it measures faster; fp16 on GPUs without bf16), FiLM split, GEMM convs; -Nsteps: fewer DDIM "
                        "steps; -compiled: + torch.compile of the UNet")  # fmt: skip
    parser.add_argument("--ddpm", action="store_true", help="add the 100-step DDPM reference row")
    parser.add_argument(
        "--device", default="cpu", type=torch_device, help="torch device (cpu, cuda)"
    )
    parser.add_argument(
        "--calls", type=positive_int, default=50, help="timed calls per row (>= 50)"
    )
    parser.add_argument(
        "--warmup", type=non_negative_int, default=5, help="untimed calls before timing"
    )
    parser.add_argument(
        "--threads", type=non_negative_int, default=0, help="torch CPU threads (0: default)"
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list of rows")
    parser.epilog = "Example: gelfusion bench --sizes small --calls 50 --json"


def machine(device) -> str:
    import torch

    from gelfusion.machine import cpu_name

    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, torch {torch.__version__}"
    return f"{cpu_name()}, {torch.get_num_threads()} threads, torch {torch.__version__}"


def observation_stream(config, device, seed: int = 0):
    """Endless batch-1 observations whose image windows slide by one frame per call."""
    import torch

    from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER

    g = torch.Generator().manual_seed(seed)
    t_o, t_t = config.n_obs_steps, config.tactile_obs_steps
    pool = 16  # distinct frames, cycled
    cam = torch.rand(pool, 3, *config.camera_shape, generator=g)
    gels = [torch.rand(pool, 3, *config.tactile_shape, generator=g) for _ in range(2)]
    k = 0
    while True:

        def window(frames, n, k=k):
            return torch.stack([frames[(k + i) % pool] for i in range(n)])[None].to(device)

        yield {
            CAMERA: window(cam, t_o),
            GEL_LEFT: window(gels[0], t_t),
            GEL_RIGHT: window(gels[1], t_t),
            EEF_POS: torch.full((1, t_o, 3), 0.1 * (k % 7), device=device),
            EEF_ROT: torch.full((1, t_o, 3), 0.05, device=device),
            GRIPPER: torch.full((1, t_o, 1), 0.04, device=device),
        }
        k += 1


def build_policy(preset: str, size: str, device, ddpm100: bool = False):
    """A random-init policy with a normaliser fitted on plausible ranges."""
    import torch

    from gelfusion import geometry
    from gelfusion.config import load_preset
    from gelfusion.models.policy import GelFusionPolicy

    overrides = []
    if ddpm100:
        overrides = ["policy.diffusion.scheduler=ddpm", "policy.diffusion.num_train_timesteps=100"]
    config = load_preset(preset, size, overrides).policy
    torch.manual_seed(0)
    policy = GelFusionPolicy(config, load_pretrained=False)
    n, t_o = 64, config.n_obs_steps
    g = torch.Generator().manual_seed(1)
    action = torch.cat(
        [
            torch.rand(n, 16, 3, generator=g),
            geometry.axis_angle_to_rot6d(torch.rand(n, 16, 3, generator=g) - 0.5),
            torch.rand(n, 16, 1, generator=g) * 0.08,
        ],
        dim=-1,
    )
    lowdim = {
        "robot0_eef_pos": torch.rand(n, t_o, 3, generator=g),
        "robot0_eef_rot_axis_angle": torch.rand(n, t_o, 3, generator=g) - 0.5,
        "robot0_gripper_width": torch.rand(n, t_o, 1, generator=g) * 0.08,
    }
    policy.fit_normalizer({"obs": lowdim, "action": action})
    return policy.to(device).eval()


def time_path(policy, device, calls: int, warmup: int, steps: int | None) -> dict:
    """Median/p95 latency (ms) of predict_action over `calls` calls after `warmup`."""
    import resource
    import time

    import torch

    stream = observation_stream(policy.config, device)
    policy.reset()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for i in range(warmup + calls):
        obs = next(stream)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        start = time.perf_counter()
        policy.predict_action(obs, seed=i, num_inference_steps=steps)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(1000.0 * (time.perf_counter() - start))
    times.sort()
    median = times[len(times) // 2]
    p95 = times[min(len(times) - 1, int(round(0.95 * (len(times) - 1))))]
    if device.type == "cuda":
        peak_mb = torch.cuda.max_memory_allocated(device) / 2**20
    else:  # process high-water mark so far (Linux reports KiB)
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"median_ms": median, "p95_ms": p95, "hz": 1000.0 / median, "peak_mem_mb": peak_mb}


def make_path(name: str, preset: str, size: str, device):
    """(policy, DDIM steps or None) for one benchmark path (names: see PATHS)."""
    if name == "reference-ddpm100":
        return build_policy(preset, size, device, ddpm100=True), None
    policy = build_policy(preset, size, device)
    if name == "reference":
        return policy, None
    if name == "cache-fp32":
        return policy.optimize_for_inference("fp32", cache_frames=True), None
    policy.optimize_for_inference("auto", cache_frames=True, compile="-compiled" in name)
    steps = int(name.rsplit("-", 1)[1][: -len("steps")]) if name.endswith("steps") else None
    return policy, steps


def benchmark(presets, sizes, paths, device_name="cpu", calls=50, warmup=5) -> list[dict]:
    """Rows: preset x size x path on one device, speed-up against the same run's reference."""
    import torch

    device = torch.device(device_name)
    rows = []
    for preset in presets:
        for size in sizes:
            reference_ms = None
            for name in paths:
                policy, steps = make_path(name, preset, size, device)
                result = time_path(policy, device, calls, warmup, steps)
                if name == "reference":
                    reference_ms = result["median_ms"]
                rows.append(
                    {
                        "preset": preset,
                        "size": size,
                        "path": name,
                        "device": device.type,
                        "precision": policy.inference_precision,
                        "denoising_steps": steps
                        or (
                            100
                            if name.endswith("ddpm100")
                            else policy.config.diffusion.num_inference_steps
                        ),
                        **result,
                        "speedup": (reference_ms / result["median_ms"]) if reference_ms else None,
                        "machine": machine(device),
                    }
                )
                del policy
                r = rows[-1]
                print(
                    f"{preset} {size} {name}: {r['median_ms']:.1f} ms", file=sys.stderr, flush=True
                )
    return rows


def print_table(rows: list[dict]) -> None:
    print(f"machine: {rows[0]['machine']}" if rows else "no rows")
    header = f"{'preset':<12}{'size':<7}{'path':<27}{'dev':<5}{'steps':>6}"
    header += f"{'median ms':>11}{'p95 ms':>9}{'Hz':>8}{'peak MB':>9}{'speedup':>9}  precision"
    print(header)
    for r in rows:
        speed = f"{r['speedup']:.2f}x" if r["speedup"] else "-"
        print(
            f"{r['preset']:<12}{r['size']:<7}{r['path']:<27}{r['device']:<5}"
            f"{r['denoising_steps']:>6}{r['median_ms']:>11.1f}{r['p95_ms']:>9.1f}{r['hz']:>8.1f}"
            f"{r['peak_mem_mb']:>9.0f}{speed:>9}  {r['precision']}"
        )
    print("peak MB on CPU: process max RSS so far (cumulative); on CUDA: max allocated per row")


def run(args) -> int:
    import torch

    from gelfusion.errors import ConfigError

    if args.calls < 1 or args.warmup < 0:
        raise ConfigError(f"--calls={args.calls} must be >= 1 and --warmup={args.warmup} >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    paths = list(args.paths)
    if args.ddpm and "reference-ddpm100" not in paths:
        paths.insert(1, "reference-ddpm100")
    if "reference" in paths:  # measured first: every speed-up is against this run's reference
        paths.remove("reference")
        paths.insert(0, "reference")
    rows = benchmark(args.presets, args.sizes, paths, args.device, args.calls, args.warmup)
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print_table(rows)
    return 0
