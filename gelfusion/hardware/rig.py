"""Rig files: one YAML naming the cameras, GelSights, robot, sync, safety and timing of a setup.

    name: fr5_gelsight
    rate_hz: 10                      # dataset / policy step rate (recording, action_dt = 1 / rate)
    cameras:                         # key -> device (index, /dev/video*, V4L2 name, or video file)
      camera0_rgb: {device: "UVC Camera", width: 640, height: 480, fps: 30, latency_s: 0.10}
      gel_left_rgb: {device: "046d:0825", fps: 30, latency_s: 0.08,
                     gelsight: {crop: [20, 20, 40, 40], size: [224, 224], background: bg_left.png}}
    robot: {type: fr5, latency_s: 0.02, gripper_latency_s: 0.05, ...}   # extra fields -> factory
    runner: {control_hz: 100, exec_latency_s: 0.1, ensemble: false}
    sync: {tolerance_s: 0.04}
    safety: {workspace_min: [...], workspace_max: [...], max_linear_speed: 0.25, ...}

`--rig sim` (or `robot: {type: sim}`) builds the simulated rig: its cameras come from the sim.
A rig is named (`sim`, `fr5_gelsight`: the files in `gelfusion/rigs/`, shipped in the package)
or given by path. Files load through `gelfusion.structured.build`, so a wrong field or type is the
same one-line `ConfigError` as in a preset; `runner`, `sync` and `safety` are typed sections.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from gelfusion import schema
from gelfusion.errors import ConfigError
from gelfusion.hardware.camera import FrameBuffer, ThreadedCapture
from gelfusion.hardware.gelsight import GelSight, GelSightConfig
from gelfusion.hardware.robot import Robot, robot_factory
from gelfusion.hardware.runner import RunnerConfig
from gelfusion.hardware.safety import SafetyLimits
from gelfusion.hardware.simrig import SimRigConfig, SimRobot, SimWorld
from gelfusion.hardware.sync import SyncConfig
from gelfusion.structured import Source, build, read_yaml

RIGS_DIR = Path(str(resources.files("gelfusion") / "rigs"))  # the rigs shipped in the package
ROBOT_TIMING = ("latency_s", "gripper_latency_s")


@dataclass
class CameraConfig:
    """One capture device; `gelsight` (crop/size/background) marks a tactile sensor."""

    device: int | str  # index, /dev/video*, V4L2 name, or a video file
    width: int | None = None
    height: int | None = None
    fps: float = 30.0
    latency_s: float = 0.0
    flush: int = 5
    gelsight: dict[str, Any] | None = None  # GelSightConfig fields (hardware/gelsight.py)


@dataclass
class RigConfig:
    """A rig file: devices, robot adapter and the typed loop, sync and safety sections."""

    name: str = ""  # defaults to the file's stem
    rate_hz: float = 10.0  # dataset / policy step rate: runner.action_dt = obs_dt = 1 / rate_hz
    cameras: dict[str, CameraConfig] = field(default_factory=dict)  # image key -> device
    robot: dict[str, Any] = field(default_factory=dict)  # type + adapter factory fields
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)  # latencies default to the devices'
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    path: str = "<built-in>"  # the file it came from (relative paths resolve against it)

    def resolve(self, path: str) -> Path:
        """A path from the rig file: relative to the file's folder, or for a rig shipped in the
        package (whose folder is not the user's to write) to the working directory."""
        p = Path(path)
        if p.is_absolute() or self.path == "<built-in>" or Path(self.path).parent == RIGS_DIR:
            return p
        return Path(self.path).parent / p

    @property
    def is_sim(self) -> bool:
        return self.robot.get("type") == "sim"

    def sync_config(self) -> SyncConfig:
        return self.sync

    def safety_limits(self) -> SafetyLimits:
        return self.safety

    def runner_config(self) -> RunnerConfig:
        """A copy of the runner section (callers set the policy's observation format on it)."""
        return dataclasses.replace(self.runner)


def available_rigs() -> list[str]:
    """Names of the rigs shipped in the package (`--rig NAME`)."""
    return sorted(p.stem for p in RIGS_DIR.glob("*.yaml"))


def rig_path(spec: str) -> Path:
    """The file of a rig given by name (shipped in the package) or by path."""
    path = Path(spec)
    if not path.suffix and (RIGS_DIR / f"{spec}.yaml").is_file():
        return RIGS_DIR / f"{spec}.yaml"
    if not path.is_file():
        raise ConfigError(
            f"rig {spec!r}: no such file, and not a built-in rig ({', '.join(available_rigs())})"
        )
    return path


def load_rig(spec: str) -> RigConfig:
    """A validated rig from a name or a YAML path. Timing the file leaves out follows the
    devices: runner.action_dt/obs_dt from rate_hz, sync latencies from cameras and robot."""
    path = rig_path(spec)
    data = read_yaml(path, "rig", allow_empty=False)
    for key in data.get("cameras") or {}:
        if key not in schema.IMAGE_KEYS:
            raise ConfigError(f"{path}: camera key {key!r} is not one of {list(schema.IMAGE_KEYS)}")
    where = Source(str(path), data)
    defaults = Source("", {"name": path.stem, "path": str(path)})
    rig = build(RigConfig, defaults, where, label=str(path))
    if rig.rate_hz <= 0:
        raise ConfigError(f"{path}: rate_hz={rig.rate_hz} must be > 0")
    derived = {
        "runner": {"action_dt": 1.0 / rig.rate_hz, "obs_dt": 1.0 / rig.rate_hz},
        "sync": {
            "camera_latency_s": {k: c.latency_s for k, c in rig.cameras.items()},
            "robot_latency_s": rig.robot.get("latency_s", 0.0),
            "gripper_latency_s": rig.robot.get("gripper_latency_s", 0.0),
        },
    }
    rig = build(RigConfig, defaults, Source(f"{path} (timing)", derived), where, label=str(path))
    if "type" not in rig.robot:
        raise ConfigError(f"{path}: robot needs a 'type' (sim, or a registered adapter)")
    if not rig.is_sim and schema.CAMERA not in rig.cameras:
        raise ConfigError(f"{path}: a hardware rig needs the main camera {schema.CAMERA!r}")
    return rig


class Rig:
    """Opened devices of a rig: camera sources (each with `.buffer`), the robot, and closing."""

    def __init__(self, config: RigConfig):
        self.config = config
        self.sources: dict[str, Any] = {}
        self.robot: Robot | None = None
        self.world = None  # the SimWorld of a sim rig

    @property
    def buffers(self) -> dict[str, FrameBuffer]:
        if self.world is not None:
            return self.world.cameras
        return {k: s.buffer for k, s in self.sources.items()}

    def open(self, robot: bool = True) -> Rig:
        """Start every camera (and the robot unless robot=False); closes what opened on failure."""
        try:
            if self.config.is_sim:
                self._open_sim()
            else:
                self._open_cameras()
                if robot:
                    fields = {
                        k: v
                        for k, v in self.config.robot.items()
                        if k not in ("type", *ROBOT_TIMING)
                    }
                    self.robot = robot_factory(self.config.robot["type"])(**fields)
        except BaseException:
            self.close()
            raise
        return self

    def _open_sim(self) -> None:
        fields = {k: v for k, v in self.config.robot.items() if k not in ("type", *ROBOT_TIMING)}
        sim = build(SimRigConfig, Source(f"{self.config.path}: robot", fields))
        self.world = SimWorld(sim).start()
        self.robot = SimRobot(self.world)

    def _open_cameras(self) -> None:
        for key, c in self.config.cameras.items():
            cap = ThreadedCapture(c.device, key, c.width, c.height, c.fps, c.flush, loop=True)
            if c.gelsight is not None:
                fields = dict(c.gelsight)
                if fields.get("background"):  # relative to the rig file
                    fields["background"] = str(self.config.resolve(fields["background"]))
                where = f"{self.config.path}: cameras.{key}.gelsight"
                cap = GelSight(cap, build(GelSightConfig, Source(where, fields)))
            self.sources[key] = cap.start()

    def close(self) -> None:
        for s in self.sources.values():
            s.close()
        self.sources = {}
        if self.world is not None:
            self.world.close()
            self.world = None

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
