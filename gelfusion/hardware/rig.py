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
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from gelfusion import schema
from gelfusion.errors import ConfigError
from gelfusion.hardware.camera import FrameBuffer
from gelfusion.hardware.robot import Robot, robot_factory
from gelfusion.hardware.runner import RunnerConfig
from gelfusion.hardware.safety import SafetyLimits
from gelfusion.hardware.sync import SyncConfig

RIGS_DIR = Path(__file__).resolve().parents[2] / "configs" / "rigs"
ROBOT_TIMING = ("latency_s", "gripper_latency_s")


@dataclass
class CameraConfig:
    """One capture device; `gelsight` (crop/size/background) marks a tactile sensor."""

    device: int | str
    width: int | None = None
    height: int | None = None
    fps: float = 30.0
    latency_s: float = 0.0
    flush: int = 5
    gelsight: dict[str, Any] | None = None


@dataclass
class RigConfig:
    name: str
    rate_hz: float = 10.0
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    robot: dict[str, Any] = field(default_factory=lambda: {"type": "sim"})
    runner: dict[str, Any] = field(default_factory=dict)
    sync: dict[str, Any] = field(default_factory=dict)
    safety: dict[str, Any] = field(default_factory=dict)
    path: str = "<built-in>"

    def resolve(self, path: str) -> Path:
        """A path from the rig file, relative to the file's folder."""
        p = Path(path)
        return p if p.is_absolute() or self.path == "<built-in>" else Path(self.path).parent / p

    @property
    def is_sim(self) -> bool:
        return self.robot.get("type") == "sim"

    def sync_config(self) -> SyncConfig:
        lat = {k: c.latency_s for k, c in self.cameras.items()}
        return _build(
            SyncConfig,
            {
                "camera_latency_s": lat,
                "robot_latency_s": self.robot.get("latency_s", 0.0),
                "gripper_latency_s": self.robot.get("gripper_latency_s", 0.0),
                **self.sync,
            },
            f"{self.path}: sync",
        )

    def safety_limits(self) -> SafetyLimits:
        return _build(SafetyLimits, self.safety, f"{self.path}: safety")

    def runner_config(self) -> RunnerConfig:
        dt = 1.0 / self.rate_hz
        return _build(
            RunnerConfig, {"action_dt": dt, "obs_dt": dt, **self.runner}, f"{self.path}: runner"
        )


def _build(cls, values: dict, where: str):
    """cls(**values) with unknown fields and bad values reported as one-line ConfigErrors."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; expected some of {sorted(names)}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{where}: {e}") from None


def load_rig(spec: str) -> RigConfig:
    """A rig from a YAML path, or a built-in name ("sim") from configs/rigs/."""
    path = Path(spec)
    if not path.suffix and (RIGS_DIR / f"{spec}.yaml").is_file():
        path = RIGS_DIR / f"{spec}.yaml"
    if not path.is_file():
        raise ConfigError(
            f"rig {spec!r}: no such file (and no built-in rig {RIGS_DIR / (spec + '.yaml')})"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if data is None:
        raise ConfigError(f"{path}: empty rig file (expected robot, cameras, safety, ...)")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    cams = data.pop("cameras", None) or {}
    if not isinstance(cams, dict):
        raise ConfigError(f"{path}: cameras must map image keys to device settings")
    cameras = {}
    for key, c in cams.items():
        if key not in schema.IMAGE_KEYS:
            raise ConfigError(f"{path}: camera key {key!r} is not one of {list(schema.IMAGE_KEYS)}")
        if not isinstance(c, dict) or "device" not in c:
            raise ConfigError(f"{path}: cameras.{key} needs at least a 'device' field")
        cameras[key] = _build(CameraConfig, c, f"{path}: cameras.{key}")
    rig = _build(
        RigConfig, {"name": path.stem, **data, "cameras": cameras, "path": str(path)}, str(path)
    )
    if "type" not in rig.robot:
        raise ConfigError(f"{path}: robot needs a 'type' (sim, or a registered adapter)")
    if not rig.is_sim and schema.CAMERA not in cameras:
        raise ConfigError(f"{path}: a hardware rig needs the main camera {schema.CAMERA!r}")
    if rig.rate_hz <= 0:
        raise ConfigError(f"{path}: rate_hz={rig.rate_hz} must be > 0")
    rig.sync_config(), rig.safety_limits(), rig.runner_config()  # validate every section now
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
        from gelfusion.hardware.simrig import SimRigConfig, SimRobot, SimWorld

        fields = {k: v for k, v in self.config.robot.items() if k not in ("type", *ROBOT_TIMING)}
        self.world = SimWorld(_build(SimRigConfig, fields, f"{self.config.path}: robot")).start()
        self.robot = SimRobot(self.world)

    def _open_cameras(self) -> None:
        from gelfusion.hardware.camera import ThreadedCapture
        from gelfusion.hardware.gelsight import GelSight, GelSightConfig

        for key, c in self.config.cameras.items():
            cap = ThreadedCapture(c.device, key, c.width, c.height, c.fps, c.flush, loop=True)
            if c.gelsight is not None:
                fields = dict(c.gelsight)
                if fields.get("background"):  # relative to the rig file
                    fields["background"] = str(self.config.resolve(fields["background"]))
                where = f"{self.config.path}: cameras.{key}.gelsight"
                cap = GelSight(cap, _build(GelSightConfig, fields, where))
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
