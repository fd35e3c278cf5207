"""The paper's three tasks (Sec. 4, Appendix C) as gymnasium environments, with scripted experts.

Each task is a package `gelfusion.sim.tasks.<name>` with the same parts:
- `scene.py`: its objects, added to the gripper's `mujoco.MjSpec`;
- `scenarios.py`: `Scenario` (seed, category, parameters), `test_scenarios()` (the documented,
  seeded evaluation set matching the paper) and `train_scenarios(n, seed)` (the demonstrations'
  mix of the paper's tables);
- `judge.py`: a pure function from the episode's progress and a state snapshot to the next
  progress and its `Outcome` (success, failure mode, furthest phase);
- `expert.py`: `Expert` (privileged scripted demonstrator: `reset(env)`, `act(obs, info) -> (10,)`);
- `labels.py`: `labels(env, info) -> Labels` and its `SPEC`: the privileged targets `gelfusion
  pretrain` regresses (positions in the TCP frame, per-pad forces; `gelfusion.sim.labels`);
- `env.py`: the env class on `gelfusion.sim.env.GelSightGripperEnv`, which owns seeding,
  `reset(seed=s, options={"scenario": sc})`, termination and the step/info loop.
The registry (`gelfusion.sim.contract.TASKS`) names those parts by import path; importing this
module registers the gym ids without importing MuJoCo.
"""

from __future__ import annotations

import dataclasses
import importlib

import gymnasium as gym

from gelfusion.sim.contract import TASKS, TaskSpec, get_task

__all__ = ["TASKS", "TaskSpec", "expert_class", "get_task", "make_env", "task_module"]


def register_envs() -> None:
    """Register `gelfusion/<Task>-v0` with gymnasium (idempotent; stores names only)."""
    for spec in TASKS.values():
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point=spec.entry_point)


register_envs()


def make_env(task: str, *, size: str = "small", max_episode_steps: int | None = None, **kwargs):
    """The task's gymnasium env at a preset image size (no checker wrapper); `kwargs` go to the
    env class (e.g. `render=False`, `config=SimConfig(...)`). `max_episode_steps` replaces the
    task's episode limit (`gym.make` alone would only add a TimeLimit, which cannot lengthen it)."""
    env = gym.make(
        get_task(task).env_id,
        size=size,
        disable_env_checker=True,
        max_episode_steps=max_episode_steps,
        **kwargs,
    )
    if max_episode_steps is not None:
        inner = env.unwrapped
        inner.config = dataclasses.replace(inner.config, max_episode_steps=max_episode_steps)
    return env


def task_module(name: str):
    """The task's package (its env class, Scenario, test_scenarios, train_scenarios, Expert,
    FAILURE_MODES, MAX_STEPS)."""
    return importlib.import_module(get_task(name).module)


def expert_class(name: str) -> type:
    """The task's scripted `Expert` class, as its registration names it."""
    return get_task(name).expert_factory()
