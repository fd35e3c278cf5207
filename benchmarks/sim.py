"""Control steps per second of the simulated GelSight gripper, and what each step spends its time on.

One env (the sensor press rig with a probe pressing the left pad, so both the contact and the
no-contact paths of the sensor run), one control step = 50 physics steps of 2 ms + the wrist
camera + two gel depth renders + two GelSight images. Run at the `small` (wrist 96, pads 64) and
`paper` (224, 224) sizes, on one core by default (llvmpipe and OpenCV limited to one thread).
Target (issue 5): >= 100 control steps/s at the small size. Prints a table and the machine.

    .venv/bin/python benchmarks/sim.py [--steps 200] [--repeats 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per size (median reported)")
    p.add_argument("--threads", type=int, default=1, help="llvmpipe / OpenCV threads")
    p.add_argument("--sizes", nargs="+", default=["small", "paper"])
    return p.parse_args()


def main() -> None:
    args = parse()
    os.environ.setdefault("LP_NUM_THREADS", str(args.threads))  # Mesa's software rasteriser
    import cv2
    import mujoco
    import numpy as np

    from gelfusion import schema
    from gelfusion.commands.sim_sensor import make_press_rig

    cv2.setNumThreads(args.threads)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores visible, "
        f"threads={args.threads}, mujoco {mujoco.__version__}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '(auto)')}"
    )
    print("note: timings on a shared machine are noisy; medians of the repeats are shown.\n")
    rows = []
    for size in args.sizes:
        rig = make_press_rig("sphere", size)
        rig.reset(seed=0)
        depths = 1e-3 * (0.5 + 0.5 * np.sin(np.arange(args.steps) / 5.0))  # pressing and releasing
        rates = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for d in depths:
                rig.press(float(d))
            rates.append(args.steps / (time.perf_counter() - t0))
        # Breakdown of one step (ms), each part timed alone on the current state.
        n = 50
        parts = {}
        t0 = time.perf_counter()
        for _ in range(n):
            mujoco.mj_step(rig.model, rig.data, nstep=rig.config.substeps)
        parts["physics (50 x 2 ms)"] = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            rig.render()
        parts["wrist RGB render"] = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            pens = {s: rig.penetration_map(s) for s in ("left", "right")}
        parts["2 gel depth renders"] = (time.perf_counter() - t0) / n
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for _ in range(n):
            for s in ("left", "right"):
                rig.gel_models[s].render(pens[s], rng)
        parts["2 GelSight images (spread, shade, noise)"] = (time.perf_counter() - t0) / n
        obs, _ = rig.press(1e-3)
        shape = (obs[schema.CAMERA].shape[0], obs[schema.GEL_LEFT].shape[0])
        rig.close()
        rows.append((size, shape, statistics.median(rates), parts))

    print(f"{'size':<6} {'wrist px':>8} {'pad px':>6} {'steps/s':>8} {'x real time (10 Hz)':>20}")
    for size, (cam, gel), rate, _ in rows:
        print(f"{size:<6} {cam:>8} {gel:>6} {rate:>8.1f} {rate / 10:>20.1f}")
    for size, _, rate, parts in rows:
        total = sum(parts.values())
        print(
            f"\n{size}: per-step breakdown (sum {total * 1e3:.2f} ms; measured step {1e3 / rate:.2f} ms)"
        )
        for name, t in sorted(parts.items(), key=lambda kv: -kv[1]):
            print(f"  {name:<42} {t * 1e3:7.2f} ms  {100 * t / total:5.1f}%")


if __name__ == "__main__":
    main()
