"""The task contract every simulated task fulfils, without MuJoCo or torch (imported by `gelfusion`).

- `CONTROL_HZ`: the one policy/action rate of the simulation and of evaluation.
- `Outcome`: what a task's judge decides after each control step (done, success, failure mode,
  the furthest task phase reached); the base env terminates on it and puts it in `info`.
- `TaskSpec`: a task's registration: gym id, env class, expert, scenarios, failure modes,
  phases and pretraining labels, named by import path so that registering imports nothing heavy
  and nothing in a cycle.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

from gelfusion.errors import SimError

CONTROL_HZ = 10  # Hz: policy actions per second in every task (physics runs at 500 Hz)


@dataclass(frozen=True)
class Outcome:
    """A judge's verdict after one control step; `phase` is the furthest task phase reached."""

    done: bool = False
    success: bool = False
    failure_mode: str | None = None
    phase: str = ""

    @property
    def terminal(self) -> bool:
        """The episode ends here: decided as a success or a named failure (a bare timeout is not)."""
        return self.done and (self.success or self.failure_mode is not None)


def _resolve(path: str) -> Any:
    """`"package.module:attr"` -> the attribute (imported on first use)."""
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class TaskSpec:
    """One registered task. Paths are `module:attr` strings, resolved on first use."""

    name: str
    env_id: str  # gymnasium id, gelfusion/<Task>-v0
    module: str  # the task's package (scene, scenarios, judge, expert, env)
    env_class: str  # the env class's name in `module`
    expert: str  # `module:attr` of the scripted expert's class
    failure_modes: tuple[str, ...]  # every failure mode the judge may report
    phases: tuple[str, ...]  # the task's phases in order; success reaches the last one
    test_trials: (
        int  # evaluation trials (len of the test scenarios; chip_pick: the paper's 10 + 10)
    )

    @property
    def entry_point(self) -> str:
        return f"{self.module}:{self.env_class}"

    def env_type(self) -> type:
        """The env class (imports MuJoCo)."""
        return _resolve(self.entry_point)

    def expert_factory(self) -> type:
        """The scripted expert's class: `Expert(privileged_contact=True, seed=0)`."""
        return _resolve(self.expert)

    def test_scenarios(self) -> list:
        """The documented, seeded evaluation set (the paper's trials)."""
        return _resolve(f"{self.module}.scenarios:test_scenarios")()

    def train_scenarios(self, n: int = 50, seed: int = 0) -> list:
        """The demonstration mix of the paper's tables."""
        return _resolve(f"{self.module}.scenarios:train_scenarios")(n, seed=seed)

    def labels(self) -> tuple[Any, Any]:
        """(labels(env, info) -> Labels, LabelSpec): the task's privileged pretraining labels
        (`<module>.labels`, see `gelfusion.sim.labels`)."""
        return _resolve(f"{self.module}.labels:labels"), _resolve(f"{self.module}.labels:SPEC")

    def gates(self) -> dict[str, type]:
        """The task's intervention gates for `gelfusion dagger` (`<module>.gates:GATES`, name ->
        class with `reset()` and `(env, info, action) -> bool`); {} for a task without them."""
        try:
            return dict(_resolve(f"{self.module}.gates:GATES"))
        except ModuleNotFoundError as err:
            if err.name != f"{self.module}.gates":
                raise
            return {}


def _task(name: str, env_id: str, env_class: str, failures, phases, trials: int) -> TaskSpec:
    module = f"gelfusion.sim.tasks.{name}"
    return TaskSpec(
        name, env_id, module, env_class, f"{module}.expert:Expert", failures, phases, trials
    )


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        _task(
            "wipe",
            "gelfusion/Wipe-v0",
            "WipeEnv",
            ("floating", "overpressure"),
            ("approach", "contact", "wipe", "wiped"),
            20,
        ),
        _task(
            "insertion",
            "gelfusion/Insertion-v0",
            "InsertionEnv",
            ("transition_collision", "continuous_collision", "grasp_failure", "wrong_hole"),
            ("grasp", "transport", "align", "insert", "release"),
            20,
        ),
        _task(
            "chip_pick",
            "gelfusion/ChipPick-v0",
            "ChipPickEnv",
            ("broken", "too_gentle", "missed_plate"),
            ("reach", "grasp", "lift", "place"),
            20,
        ),
    )
}


def get_task(name: str) -> TaskSpec:
    if name not in TASKS:
        raise SimError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}")
    return TASKS[name]
