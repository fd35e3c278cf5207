"""MuJoCo simulation: a floating parallel gripper with two simulated GelSight pads and a wrist camera.

`GelSightGripperEnv` (env.py) is the gymnasium base class the tasks subclass; `gelsight.py` is
the optical model of the pads; `render.py` picks a headless OpenGL backend. The names below load
on first use, so `import gelfusion` (which registers the tasks) pulls in neither MuJoCo nor torch.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Contact": "gelfusion.sim.env",
    "GelSightGripperEnv": "gelfusion.sim.env",
    "Grasp": "gelfusion.sim.env",
    "SimConfig": "gelfusion.sim.env",
    "GelSightConfig": "gelfusion.sim.gelsight",
    "GelSightModel": "gelfusion.sim.gelsight",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'gelfusion.sim' has no attribute {name!r}")
