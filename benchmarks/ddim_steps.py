"""Task success against the number of DDIM steps (fewer steps only where success holds).

Evaluates one trained policy on the task's test scenarios at each DDIM step count, with the same
scenarios and the same diffusion seed, and prints a table (success, 95% Wilson interval, failure
modes) with the machine it ran on. Each count's results.json goes to OUT/steps_N; a finished
count is reused on a rerun.

    .venv/bin/python benchmarks/ddim_steps.py --policy runs/ablate/wipe_small_r2/gelfusion/seed0/policy \
        --task wipe --steps 16 8 4 --report results/wipe/ddim_steps.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="exported policy directory (RUN_DIR/policy)")
    p.add_argument("--task", required=True, help="wipe | insertion | chip_pick")
    p.add_argument("--steps", type=int, nargs="+", default=[16, 8, 4], help="DDIM step counts")
    p.add_argument("--trials", type=int, default=None, help="default: the paper's per task")
    p.add_argument("--workers", type=int, default=1, help="parallel rollout processes")
    p.add_argument("--out", default=None, help="default: POLICY/../ddim_steps")
    p.add_argument("--report", default=None, help="also write the table (markdown) here")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead")
    return p.parse_args()


def main() -> int:
    args = parse()
    from gelfusion.ablation import git_revision
    from gelfusion.eval import AgentSpec, evaluate
    from gelfusion.machine import describe

    policy = Path(args.policy)
    if not (policy / "config.json").is_file():
        print(f"error: {policy}: not an exported policy (no config.json)", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else policy.parent / "ddim_steps"
    rows = []
    for n in args.steps:
        path = out / f"steps_{n}" / "results.json"
        t0 = time.time()
        if path.is_file():
            res = json.loads(path.read_text())
        else:
            spec = AgentSpec(policy=str(policy), num_inference_steps=n)
            res = evaluate(
                args.task,
                spec,
                path.parent,
                trials=args.trials,
                workers=args.workers,
                progress=False,
            )
        lo, hi = res["success_rate_ci95"]
        rows.append(
            {
                "ddim_steps": n,
                "trials": res["trials"],
                "successes": res["successes"],
                "success_rate": res["success_rate"],
                "ci95": [lo, hi],
                "failure_modes": res["failure_modes"],
                "eval_min": round((time.time() - t0) / 60, 1),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    lines = [
        f"# Success against DDIM steps: {args.task}",
        "",
        f"- policy: {policy}",
        f"- command: python benchmarks/ddim_steps.py {' '.join(sys.argv[1:])}",
        f"- git revision: {git_revision()}",
        f"- machine: {describe()}",
        "",
        "| DDIM steps | success | 95% CI | failure modes |",
        "|---|---|---|---|",
    ]
    for r in rows:
        modes = ", ".join(f"{k} {v}" for k, v in r["failure_modes"].items() if v) or "none"
        lines.append(
            f"| {r['ddim_steps']} | {r['successes']}/{r['trials']} ({r['success_rate']:.0%}) "
            f"| {r['ci95'][0]:.0%}-{r['ci95'][1]:.0%} | {modes} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
