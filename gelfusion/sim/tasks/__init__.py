"""The paper's three tasks (Sec. 4, Appendix C) as gymnasium environments, with scripted experts.

Each task module (`wipe`, `insertion`, `chip_pick`) defines, with the same names:
- an env class (subclass of `gelfusion.sim.env` 's base env), registered below;
- `Scenario` (a dataclass: seed, category, parameters) with `test_scenarios()` (the documented,
  seeded evaluation set matching the paper) and `train_scenarios(n, seed)` (the demonstration mix
  of the paper's tables); `env.reset(seed=s, options={"scenario": sc})` plays one scenario;
- `Expert` (privileged scripted demonstrator: `reset(env)`, `act(obs, info) -> (10,)`);
- `FAILURE_MODES`: the task's named failure modes; `MAX_STEPS` at 10 Hz.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from gelfusion.errors import SimError


@dataclass(frozen=True)
class TaskSpec:
    name: str
    env_id: str
    module: str
    env_class: str
    test_trials: int  # the paper's number of evaluation trials


TASKS: dict[str, TaskSpec] = {
    "wipe": TaskSpec("wipe", "gelfusion/Wipe-v0", "gelfusion.sim.tasks.wipe", "WipeEnv", 20),
    "insertion": TaskSpec(
        "insertion", "gelfusion/Insertion-v0", "gelfusion.sim.tasks.insertion", "InsertionEnv", 20
    ),
    "chip_pick": TaskSpec(
        "chip_pick", "gelfusion/ChipPick-v0", "gelfusion.sim.tasks.chip_pick", "ChipPickEnv", 10
    ),
}


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise SimError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}")
    return TASKS[name]


def task_module(name: str):
    """The task's module (Scenario, test_scenarios, train_scenarios, Expert, FAILURE_MODES)."""
    return importlib.import_module(get_task(name).module)


def register_envs() -> None:
    """Register `gelfusion/<Task>-v0` with gymnasium (idempotent; imported lazily)."""
    import gymnasium as gym

    for spec in TASKS.values():
        if spec.env_id not in gym.registry:
            gym.register(id=spec.env_id, entry_point=f"{spec.module}:{spec.env_class}")


register_envs()


def expert_class(name: str):
    """The task's scripted `Expert` (in the task module or in `<task>_expert`)."""
    mod = task_module(name)
    if hasattr(mod, "Expert"):
        return mod.Expert
    return importlib.import_module(f"{get_task(name).module}_expert").Expert
