"""MuJoCo simulation: a floating parallel gripper with two simulated GelSight pads and a wrist camera.

`GelSightGripperEnv` (env.py) is the gymnasium base env the tasks (`tasks/<name>/`) build on;
`gelsight.py` is the optical model of the pads; `render.py` picks a headless OpenGL backend;
`contract.py` holds the task registry, `Outcome` and `CONTROL_HZ`. `make_env(task, size=...)` is
the one way to build a task env. The env classes load on first use, so `import gelfusion` (which
registers the tasks) pulls in neither MuJoCo nor torch.
"""

from __future__ import annotations

import importlib

from gelfusion.sim.contract import CONTROL_HZ, TASKS, Outcome, TaskSpec, get_task

_EXPORTS = {
    "Contact": "gelfusion.sim.env",
    "GelSightGripperEnv": "gelfusion.sim.env",
    "Grasp": "gelfusion.sim.env",
    "SimConfig": "gelfusion.sim.env",
    "GelSightConfig": "gelfusion.sim.gelsight",
    "GelSightModel": "gelfusion.sim.gelsight",
    "make_env": "gelfusion.sim.tasks",
}

__all__ = [
    "CONTROL_HZ",
    "TASKS",
    "Contact",
    "GelSightConfig",
    "GelSightGripperEnv",
    "GelSightModel",
    "Grasp",
    "Outcome",
    "SimConfig",
    "TaskSpec",
    "get_task",
    "make_env",
]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'gelfusion.sim' has no attribute {name!r}")
