"""The `Robot` protocol the runner and recorder talk to, and the registry of implementations.

A robot reads its end-effector state with a host monotonic timestamp, accepts an end-effector
pose target plus a gripper width (and grip force limit), and stops. Implementations:

- `"sim"` (built into the rig loader): `gelfusion.hardware.simrig.SimRobot`, the MuJoCo
  floating GelSight gripper.
- Vendor adapters (e.g. the paper's Fairino FR5 at 100 Hz): not shipped, since the vendor SDK is
  not available to test against. Write a class with the three methods below, then either call
  `register_robot("fr5", factory)` before building the rig, or expose it as a Python entry point
  in your package:

      [project.entry-points."gelfusion.robots"]
      fr5 = "my_lab.fr5_adapter:make_fr5"

  and set `robot: {type: fr5, ...}` in the rig YAML; the factory receives the `robot:` mapping
  (minus `type`) as keyword arguments. An adapter's duties: `get_state()` returns the measured
  flange/TCP pose in the base frame (axis-angle) with the host time the SDK reply arrived;
  `command()` forwards a Cartesian servo target (the runner calls it at `control_hz`, already
  interpolated and safety-filtered) and must not block longer than one control period; `stop()`
  halts motion in the controller (e.g. the SDK's stop/pause call), not only in Python.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Protocol, runtime_checkable

import numpy as np

from gelfusion.errors import ConfigError


@dataclass(frozen=True)
class RobotState:
    """Measured end-effector state; `timestamp` is host time.monotonic() when it was read."""

    timestamp: float
    pos: np.ndarray  # (3,) metres, base frame
    rotvec: np.ndarray  # (3,) axis-angle
    gripper_width: float  # metres
    gripper_force: float = 0.0  # newtons, 0 when the gripper does not measure it


@dataclass(frozen=True)
class PoseCommand:
    """End-effector pose target and gripper command."""

    pos: np.ndarray  # (3,) metres
    rotvec: np.ndarray  # (3,) axis-angle
    gripper_width: float  # metres
    gripper_force: float = 0.0  # grip force limit, newtons

    @staticmethod
    def from_state(state: RobotState) -> PoseCommand:
        return PoseCommand(state.pos.copy(), state.rotvec.copy(), state.gripper_width, 0.0)


@runtime_checkable
class Robot(Protocol):
    """What the runner needs from an arm + gripper."""

    def get_state(self) -> RobotState: ...

    def command(self, cmd: PoseCommand) -> None: ...

    def stop(self) -> None: ...


_REGISTRY: dict[str, Callable[..., Robot]] = {}


def register_robot(name: str, factory: Callable[..., Robot]) -> None:
    """Make `robot: {type: name}` in a rig file build robots with `factory(**fields)`."""
    _REGISTRY[name] = factory


def robot_factory(name: str) -> Callable[..., Robot]:
    """The registered factory for `name`, looking in the `gelfusion.robots` entry points too."""
    if name not in _REGISTRY:
        for ep in entry_points(group="gelfusion.robots"):
            if ep.name == name:
                _REGISTRY[name] = ep.load()
    if name not in _REGISTRY:
        known = sorted(set(_REGISTRY) | {ep.name for ep in entry_points(group="gelfusion.robots")})
        raise ConfigError(
            f"robot.type {name!r} is not registered (known: {known}); see gelfusion/hardware/robot.py "
            "for how to add a vendor adapter"
        )
    return _REGISTRY[name]
