"""Control steps per second of the simulated GelSight gripper, and what each step spends its time on.

One env (the sensor press rig with a probe pressing the left pad, so both the contact and the
no-contact paths of the sensor run), one control step = 50 physics steps of 2 ms + the wrist
camera + two gel depth renders + two GelSight images. Run at the `small` (wrist 96, pads 64) and
`paper` (224, 224) sizes, on one core by default (llvmpipe and OpenCV limited to one thread).
Target: >= 100 control steps/s at the small size. Prints a table and the machine.

    .venv/bin/python benchmarks/sim.py [--steps 200] [--repeats 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per size (median reported)")
    p.add_argument("--threads", type=int, default=1, help="llvmpipe / OpenCV threads")
    p.add_argument("--sizes", nargs="+", default=["small", "paper"])
    return p.parse_args()


def measure(size: str, steps: int, repeats: int):
    """(size, (wrist px, pad px), wall steps/s, CPU steps/s, {part: CPU s per step})."""
    import mujoco
    import numpy as np

    from gelfusion import schema
    from gelfusion.commands.sim_sensor import make_press_rig

    rig = make_press_rig("sphere", size)
    rig.reset(seed=0)
    depths = 1e-3 * (0.5 + 0.5 * np.sin(np.arange(steps) / 5.0))  # pressing and releasing
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for d in depths:
            rig.press(float(d))
        wall.append(steps / (time.perf_counter() - t0))
        cpu.append(steps / (time.process_time() - c0))
    # Breakdown of one step in process CPU time (ms), each part timed alone on the current state.
    (ch, cw), (gh, gw) = rig.config.camera_size, rig.config.gel_size
    views = [(rig.wrist_cam, rig._wrist_opt, cw, ch, "rgb")] + [
        (rig.depth_cam[s], rig._depth_opt[s], gw, gh, "depth") for s in ("left", "right")
    ]
    renderer = rig._renderer_()
    rng = np.random.default_rng(0)
    pens = {}

    def physics():
        mujoco.mj_step(rig.model, rig.data, nstep=rig.config.substeps)

    def gl():
        _, *d = renderer.views(rig.data, views)
        pens.update(
            {s: np.maximum(rig.gel_surface_dist - x, 0) for s, x in zip(("left", "right"), d)}
        )

    def sensor():
        for s in ("left", "right"):
            rig.gel_models[s].render(pens[s], rng)

    parts = {}
    for name, fn in [
        ("physics (50 x 2 ms)", physics),
        ("GL: wrist RGB + 2 gel depths, one readback", gl),
        ("2 GelSight images (spread, shade, noise)", sensor),
    ]:
        c0 = time.process_time()
        for _ in range(50):
            fn()
        parts[name] = (time.process_time() - c0) / 50
    parts["rest (python: action, contacts, info)"] = max(
        0.0, 1.0 / statistics.median(cpu) - sum(parts.values())
    )
    obs, _ = rig.press(1e-3)
    shape = (obs[schema.CAMERA].shape[0], obs[schema.GEL_LEFT].shape[0])
    rig.close()
    return size, shape, statistics.median(wall), statistics.median(cpu), parts


def main() -> None:
    args = parse()
    os.environ.setdefault("LP_NUM_THREADS", str(args.threads))  # Mesa's software rasteriser
    import cv2
    import mujoco

    from gelfusion.machine import cpu_name

    cv2.setNumThreads(args.threads)
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores visible, "
        f"threads={args.threads}, mujoco {mujoco.__version__}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '(auto)')}"
    )
    print("note: timings on a shared machine are noisy; medians of the repeats are shown.\n")
    rows = [measure(size, args.steps, args.repeats) for size in args.sizes]

    print(
        f"{'size':<6} {'wrist px':>8} {'pad px':>6} {'steps/s wall':>12} {'steps/s CPU':>11} {'x real time':>11}"
    )
    for size, (cam, gel), rate, cpu_rate, _ in rows:
        print(f"{size:<6} {cam:>8} {gel:>6} {rate:>12.1f} {cpu_rate:>11.1f} {rate / 10:>11.1f}")
    print(
        "(steps/s CPU = steps per second of this process's CPU time: the uncontended one-core rate)"
    )
    for size, _, _, cpu_rate, parts in rows:
        print(f"\n{size}: per-step CPU time {1e3 / cpu_rate:.2f} ms")
        for name, t in sorted(parts.items(), key=lambda kv: -kv[1]):
            print(f"  {name:<44} {t * 1e3:7.2f} ms  {100 * t * cpu_rate:5.1f}%")


if __name__ == "__main__":
    main()
