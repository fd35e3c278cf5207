"""Insertion over the hole: does a policy's target move with where the peg sits in the hand?

    python benchmarks/insertion_offset.py RUN_A/policy RUN_B/policy --episodes 20

Runs the privileged expert with grasps up to `--grasp-offset` (default 6 mm) off the peg's centre
on training scenarios whose coarse alignment needs no correction (scenario seed 5000, never the
test set). The carried tip then sits millimetres off the TCP along the pads, and the expert puts
the tip, not the TCP, over the hole: its target is the hole minus that offset (the hand-eye
offset it measured once lifted). At every step of its "lower" and "align" phases (the peg carried
down over the hole, before any touch) each policy predicts a chunk from the same history (the
mean of `--draws` draws), and its first action is compared with the expert's.

With o the tip's offset from the commanded TCP along the pads (x; the closing fingers centre the
peg across them) and e the policy's target minus the expert's, a policy that compensates the
offset has e independent of o (slope 0); one that brings the TCP over the hole has e = o (slope
1). The table gives that slope, the RMSE of e in xy, and the RMSE of o (what ignoring it costs).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from gelfusion.data.transforms import stack_observations
from gelfusion.machine import describe
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import IMAGE_KEYS
from gelfusion.sim.tasks import make_env, task_module

PHASES = ("align",)  # the target over the hole, coming down: lowered by 1.5 mm per step


def _inputs(policy):
    """(image sizes, low-dim keys, history length) that `stack_observations` needs."""
    shapes = policy.expected_shapes()
    cfg = policy.config
    sizes = {k: tuple(s[-2:]) for k, s in shapes.items() if k in IMAGE_KEYS}
    lowdim = [k for k in shapes if k not in IMAGE_KEYS]
    return sizes, lowdim, max(cfg.n_obs_steps, cfg.tactile_obs_steps) * cfg.obs_stride


def run_episode(env, expert, scenario, policies, draws: int, seed: int) -> list[dict]:
    """One expert episode; per lower/align step the offset, the expert's and the policies' xy."""
    obs, info = env.reset(seed=scenario.seed, options={"scenario": scenario})
    expert.reset(env.unwrapped)
    inputs = [_inputs(p) for p in policies]
    keep = max(n for _, _, n in inputs)
    history, rows = [obs] * keep, []
    while True:
        phase = expert.phase
        action = expert.act(obs, info)
        if phase in PHASES and expert.tip_in_hand is not None:
            row = {"offset": expert.tip_in_hand[:2] * 1e3, "expert": action[:2] * 1e3, "policy": []}
            for policy, (sizes, lowdim, n) in zip(policies, inputs):
                cfg = policy.config
                batch = stack_observations(
                    history[-n:],
                    sizes,
                    lowdim,
                    n_obs_steps=cfg.n_obs_steps,
                    tactile_obs_steps=cfg.tactile_obs_steps,
                    obs_stride=cfg.obs_stride,
                    crop_ratio=0.95,
                )
                chunks = policy.sample_actions(batch, draws, seed=seed)  # (1, K, H, 10)
                row["policy"].append(chunks[0, :, 0, :2].mean(0).numpy() * 1e3)
            rows.append(row)
        obs, _, terminated, truncated, info = env.step(action)
        history = (history + [obs])[-keep:]
        if terminated or truncated:
            return rows


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y on x (with an intercept)."""
    x = x - x.mean()
    return float((x * (y - y.mean())).sum() / max((x * x).sum(), 1e-12))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="exported policy directories")
    ap.add_argument("--episodes", type=int, default=20, help="expert episodes to run")
    ap.add_argument("--grasp-offset", type=float, default=0.006, help="m, the expert's close")
    ap.add_argument("--draws", type=int, default=4, help="chunks drawn per prediction, averaged")
    ap.add_argument("--seed", type=int, default=5000, help="training-scenario seed")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policies = [GelFusionPolicy.from_pretrained(p).eval() for p in args.policies]
    module = task_module("insertion")
    pool = [
        s
        for s in module.train_scenarios(4 * args.episodes, seed=args.seed)
        if not s.contact_corrected
    ][: args.episodes]
    env = make_env("insertion", size="small")
    rows, t0 = [], time.time()
    for i, sc in enumerate(pool):
        expert = module.Expert(True, seed=i, grasp_offset=args.grasp_offset)
        rows += run_episode(env, expert, sc, policies, args.draws, seed=i)
    env.close()
    o = np.stack([r["offset"] for r in rows])  # (N, 2) mm
    print(
        f"{len(pool)} expert episodes (grasps up to {args.grasp_offset * 1e3:.0f} mm off), "
        f"{len(rows)} align steps, {time.time() - t0:.0f} s on {describe(1)}; tip off the TCP: "
        f"spread x / y {o[:, 0].std():.1f} / {o[:, 1].std():.1f} mm, RMSE of ignoring it "
        f"{np.sqrt((o**2).sum(1).mean()):.1f} mm"
    )
    print(
        "\n| policy | slope along the pads (0: compensates, 1: TCP over the hole) | RMSE to the expert's target |"
    )
    print("|---|---|---|")
    for k, path in enumerate(args.policies):
        e = np.stack([r["policy"][k] for r in rows]) - np.stack([r["expert"] for r in rows])
        rmse = np.sqrt((e**2).sum(1).mean())
        print(f"| {path} | {slope(o[:, 0], e[:, 0]):+.2f} | {rmse:.1f} mm |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
