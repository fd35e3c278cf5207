"""Closed-loop evaluation in simulation: roll an agent out on a task's scenarios and report.

`rollout.py` is the loop, `agents.py` what it rolls out (policy, expert, hold; `AgentSpec`),
`report.py` the intervals, results.json, the table and the plot. `evaluate` ties them together,
in this process or in a pool of spawned worker processes (one env and one agent per worker).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from pathlib import Path

import torch
from tqdm import tqdm

from gelfusion.config import DEFAULT_SIZE
from gelfusion.eval.agents import AGENT_KINDS, AgentSpec, exported_config
from gelfusion.eval.report import (
    aggregate,
    format_table,
    plot_trial,
    trial_to_plot,
    wilson_interval,
)
from gelfusion.eval.rollout import TrialResult, run_trial, select_scenarios
from gelfusion.io import write_json_atomic
from gelfusion.sim import make_env
from gelfusion.sim.tasks import get_task
from gelfusion.threads import policy_threads

__all__ = [
    "AGENT_KINDS",
    "AgentSpec",
    "TrialResult",
    "aggregate",
    "evaluate",
    "exported_config",
    "format_table",
    "run_trial",
    "select_scenarios",
    "wilson_interval",
]

Job = tuple[int, int, object, Path | None]  # (index, seed, scenario, video path)


def run_trials(
    task: str, size: str, spec: AgentSpec, jobs: list[Job], on_result=None
) -> list[tuple[int, TrialResult]]:
    """Roll out `jobs` with one env and one agent; [(job index, result)] in the given order."""
    env = make_env(task, size=size, camera_size=spec.camera_size(size))
    try:
        agent = spec.build(task, env)
        results = []
        for i, seed, scenario, video in jobs:
            results.append((i, run_trial(env, agent, seed, scenario, video_path=video)))
            if on_result is not None:
                on_result()
        return results
    finally:
        env.close()


def _worker_trials(task: str, size: str, spec: AgentSpec, jobs: list[Job]):
    torch.set_num_threads(1)  # the pool's processes share the cores
    return run_trials(task, size, spec, jobs)


def evaluate(
    task: str,
    spec: AgentSpec,
    out_dir: str | os.PathLike,
    size: str = DEFAULT_SIZE,
    scenarios: str = "test",
    trials: int | None = None,
    video_dir=None,
    workers: int = 1,
    plot: bool = True,
    progress: bool = True,
    store: str | os.PathLike | None = None,
    split: tuple[float, int] | None = None,
) -> dict:
    """Roll `spec`'s agent out on the task's scenarios; write results.json (+ plot, videos).
    `store` and `split`: whose episodes 'train' / 'val' scenarios are (`select_scenarios`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs: list[Job] = []
    for i, sc in enumerate(select_scenarios(task, scenarios, trials, store, split)):
        video = Path(video_dir) / f"trial_{i:02d}_seed{sc.seed}.mp4" if video_dir else None
        jobs.append((i, int(sc.seed), sc, video))
    bar = tqdm(total=len(jobs), desc=f"eval {task}", disable=not progress, unit="trial")
    done: dict[int, TrialResult] = {}
    if workers <= 1:
        # the policy's train.cpu_threads (the small size's 1: its inference is overhead-bound too)
        requested = (
            exported_config(spec.policy).train.cpu_threads if spec.kind == "policy" else None
        )
        with policy_threads(requested):
            done.update(run_trials(task, size, spec, jobs, on_result=bar.update))
    else:
        ctx = mp.get_context("spawn")  # fresh interpreters: GL contexts do not survive fork
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            chunks = [jobs[k::workers] for k in range(workers) if jobs[k::workers]]
            futures = [pool.submit(_worker_trials, task, size, spec, c) for c in chunks]
            for future in as_completed(futures):
                for i, result in future.result():
                    done[i] = result
                    bar.update()
    bar.close()
    results = [done[i] for i in sorted(done)]
    meta = {
        "agent": asdict(spec),  # JSON-native: kind, policy path, ints, null for the defaults
        "size": size,
        "scenarios": scenarios,
        "store": None if store is None or scenarios == "test" else str(store),
    }
    spec = get_task(task)  # the registration: one source for failure modes and phases
    summary = aggregate(task, results, spec.failure_modes, meta, phases=spec.phases)
    write_json_atomic(out_dir / "results.json", summary)
    if plot and results:
        plot_trial(trial_to_plot(results), out_dir / "attention.png")
    return summary
