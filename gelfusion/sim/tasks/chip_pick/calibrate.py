"""Measure the demonstrations' force proxy: `python -m gelfusion.sim.tasks.chip_pick.calibrate`.

`--calibrate [--size small|paper]` runs the privileged expert on train_scenarios(50, seed=0) and
prints the mean and spread of the force proxy at maximal deformation: the value stored in
`chip_pick.judge.DEMO_FORCE_PROXY` per GelSight image width. `--test` / `--vision` play the test
scenarios / the vision-estimate expert instead.
"""

from __future__ import annotations

import argparse

import numpy as np

from gelfusion.sim.tasks.chip_pick.env import ChipPickEnv
from gelfusion.sim.tasks.chip_pick.expert import Expert, run_episode
from gelfusion.sim.tasks.chip_pick.scenarios import test_scenarios, train_scenarios


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--calibrate", action="store_true", help="measure the demonstrations' force proxy"
    )
    p.add_argument("--size", default="small", choices=("small", "paper"))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--vision", action="store_true", help="the vision-only expert")
    p.add_argument("--test", action="store_true", help="run the 20 test scenarios instead")
    args = p.parse_args(argv)
    # calibrating: no band yet (NaN), so "success" means intact and delivered to the plate
    env = ChipPickEnv(size=args.size, demo_force_proxy=float("nan") if args.calibrate else None)
    scen = test_scenarios() if args.test else train_scenarios(args.episodes, seed=0)
    expert = Expert(privileged_contact=not args.vision)
    proxies, wins = [], 0
    for sc in scen:
        out = run_episode(env, expert, sc)
        proxies.append(out["peak_force_proxy"])
        wins += bool(out["success"])
        print(
            f"{sc.seed} {sc.category:14s} L={sc.length * 1000:.1f}mm k={sc.stiffness:.0f} "
            f"peakF={out['peak_force']:.2f} proxy={out['peak_force_proxy']:.4f} "
            f"rel={out['relative_force']:.2f} {out['failure_mode'] or 'success'} steps={out['steps']}"
        )
    proxies = np.asarray(proxies)
    print(
        f"success {wins}/{len(scen)}; proxy mean {proxies.mean():.4f} std {proxies.std():.4f} "
        f"(cv {proxies.std() / proxies.mean():.3f}) at gel size {env.config.gel_size}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
