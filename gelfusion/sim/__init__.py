"""MuJoCo simulation: a floating parallel gripper with two simulated GelSight pads and a wrist camera.

`GelSightGripperEnv` (env.py) is the gymnasium base class the tasks subclass; `gelsight.py` is
the optical model of the pads; `render.py` picks a headless OpenGL backend.
"""

from gelfusion.sim.env import Contact, GelSightGripperEnv, Grasp, SimConfig
from gelfusion.sim.gelsight import GelSightConfig, GelSightModel

__all__ = ["Contact", "GelSightConfig", "GelSightGripperEnv", "GelSightModel", "Grasp", "SimConfig"]
