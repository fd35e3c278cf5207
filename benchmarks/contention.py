"""Training-step speed beside another CPU-bound process: does the thread policy survive sharing?

    python benchmarks/contention.py                      # small preset, batch 16, 12 steps each
    python benchmarks/contention.py --competitor torch   # the competitor is a 1-thread torch job

Each configuration (torch threads x OpenMP wait policy) times the small preset's Trainer step
(`benchmarks/train_step.py --child`, fp32 or the preset's precision) twice: on the idle machine
and while one competitor process runs flat out. The competitor is either a pure-Python busy loop
("python", one core, no OpenMP) or a single-thread torch matrix-multiply loop ("torch"), the two
kinds of neighbour a training run meets (a simulator rollout, another training job). The
"gelfusion policy" row is what the command picks by itself (`gelfusion.threads.configure_cpu`:
passive waits, one thread per core); "+ governor" adds the opt-in thread governor.
Idle and busy runs alternate, so slow drifts of the machine's load hit both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

COMPETITORS = {
    "python": "while True: pass",
    "torch": (
        "import torch\ntorch.set_num_threads(1)\na = torch.randn(512, 512)\n"
        "while True:\n    a = torch.tanh(a @ a * 1e-3)"
    ),
}

# name -> environment for the child (None: leave unset, the child's own defaults decide)
CONFIGS = {
    "2 threads, default wait (torch's default)": {"OMP_NUM_THREADS": "2", "OMP_WAIT_POLICY": None},
    "2 threads, PASSIVE": {"OMP_NUM_THREADS": "2", "OMP_WAIT_POLICY": "PASSIVE"},
    "1 thread": {"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": None},
    "gelfusion policy": {"GELFUSION_CONFIGURE_CPU": "1"},
    "gelfusion policy + governor": {
        "GELFUSION_CONFIGURE_CPU": "1",
        "GELFUSION_ADAPTIVE_THREADS": "1",
    },
}


def run_child(
    env_over: dict, steps: int, warmup: int, batch: int, precision: str, recipe: str = "e2e"
) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    for k, v in env_over.items():
        if v is not None:
            env[k] = v
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "train_step.py"),
        "--child",
        "small",
        precision,
        "trainer",
        str(batch),
        str(steps),
        str(warmup),
        recipe,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    found = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode or not found:
        raise RuntimeError((proc.stderr or proc.stdout).strip().splitlines()[-1:])
    return json.loads(found[0][len("RESULT ") :])


def main() -> int:
    from gelfusion.machine import describe

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--competitor", choices=sorted(COMPETITORS), default="python")
    parser.add_argument("--steps", type=int, default=12, help="measured steps per run")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--precision", default="no", choices=["no", "bf16"])
    parser.add_argument(
        "--recipe",
        default="e2e",
        choices=["e2e", "frozen"],
        help="e2e: encoders trained with the head; frozen: cached features, the head alone "
        "(`benchmarks/train_step.py`'s recipes)",
    )
    parser.add_argument("--repeats", type=int, default=2, help="idle/busy pairs per configuration")
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    rows = []
    load_before = os.getloadavg()[0]
    for name in args.configs:
        idle, busy = [], []
        run_args = (
            CONFIGS[name],
            args.steps,
            args.warmup,
            args.batch_size,
            args.precision,
            args.recipe,
        )
        for _ in range(args.repeats):
            r = run_child(*run_args)
            idle.append(r["median_s"])
            comp = subprocess.Popen([sys.executable, "-c", COMPETITORS[args.competitor]])
            try:
                time.sleep(1.0)  # let it reach full speed
                r = run_child(*run_args)
                busy.append(r["median_s"])
            finally:
                comp.kill()
                comp.wait()
        row = {
            "config": name,
            "idle_s": statistics.median(idle),
            "busy_s": statistics.median(busy),
        }
        row["slowdown"] = row["busy_s"] / row["idle_s"]
        rows.append(row)
        print(f"  done {name}: {row}", file=sys.stderr)

    fastest_idle = min(r["idle_s"] for r in rows)
    print(f"machine: {describe()}")
    print(
        f"load average before/after: {load_before:.1f} / {os.getloadavg()[0]:.1f}; small preset, "
        f"batch {args.batch_size}, {'fp32' if args.precision == 'no' else 'bf16'}, {args.recipe} "
        f"recipe, Trainer step, "
        f"median of {args.steps} steps x {args.repeats} runs; competitor: {args.competitor}"
    )
    print()
    print(
        "| threads, wait policy | idle s/step | beside 1 competitor s/step | slowdown "
        "| busy vs fastest idle |"
    )
    print("|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['config']} | {r['idle_s']:.3f} | {r['busy_s']:.3f} | {r['slowdown']:.2f}x "
            f"| {r['busy_s'] / fastest_idle:.2f}x |"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
