"""Gymnasium base env: a floating parallel gripper with two simulated GelSight pads and a wrist camera.

The gripper follows a 10-D absolute action (TCP position, 6D rotation rows, gripper width) through
a compliant weld to a mocap target, so it behaves like an impedance-controlled arm: commanding the
TCP 5 mm into a surface presses with a force that grows with those 5 mm. The base env owns the
episode: seeding, `reset(seed=..., options={"scenario": ...})` (a scenario's own seed when no seed
is given), the step/info loop and termination, which follows the `Outcome` the task's judge
returns after every control step. Tasks subclass it and override the hooks in the "task hooks"
block (scene objects added to the gripper's `mujoco.MjSpec`, the scenario, randomisation, an
object already grasped, per-step effects, the judge's state snapshot, info, reward).
Observations follow the dataset schema; `info` holds privileged state (never for the policy).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from gelfusion import schema
from gelfusion.config import SIZES  # the one table of image sizes
from gelfusion.errors import SimError
from gelfusion.geometry import matrix_to_axis_angle, rot6d_to_matrix
from gelfusion.sim.contract import CONTROL_HZ, Outcome
from gelfusion.sim.gelsight import GelSightConfig, GelSightModel
from gelfusion.sim.render import MultiCameraRenderer

ASSETS = Path(__file__).parent / "assets"
GRIPPER_XML = ASSETS / "gripper.xml"
SIDES = ("left", "right")
CAMERA_PX = (8, 1024)  # the wrist camera sizes a camera_size may ask for, per side
MAX_WIDTH = 0.09  # m, gap between the gel surfaces when fully open
# Gripper pointing down (+z of the TCP frame along world -z), fingers opening along world -+y.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class SimConfig:
    """Simulation settings shared by every task; `SimConfig.for_size("small"|"paper")` for presets."""

    control_hz: float = float(CONTROL_HZ)  # policy / action rate
    physics_dt: float = 0.002  # s per MuJoCo step
    camera_size: tuple[int, int] = (96, 96)  # wrist camera (height, width)
    gel_size: tuple[int, int] = (64, 64)  # each GelSight image (height, width)
    # Vertical field of view of the wrist camera (degrees); None: the task's own (each task env's
    # `wrist_fovy_deg`). The paper's lens is a 150-degree (diagonal) fisheye; MuJoCo renders pinhole.
    wrist_fovy_deg: float | None = None
    # The wrist camera's view axis, turned this many degrees from the approach axis toward the
    # gripper's axis (negative: away from it); None: the task's own (`wrist_tilt_deg`), where
    # None is gripper.xml's mount (20 degrees).
    wrist_tilt_deg: float | None = None
    coupling_timeconst: float = 0.1  # s: weld solref time constant; ~2 kN/m (stiffness ~ 1/tc^2)
    coupling_dampratio: float = 1.0
    gripper_kp: float = 2000.0  # N/m on the width command (the pads add compliance in series)
    gripper_force_limit: float = 40.0  # N, the width actuator's force range
    max_episode_steps: int = 300  # control steps before truncation
    settle_steps: int = 150  # physics steps at reset so grasps and contacts come to rest
    interp_chunks: int = 5  # the target moves to the new action in this many equal chunks
    render: bool = True  # False: no images (physics-only rollouts, e.g. for experts' checks)
    gelsight: GelSightConfig = field(default_factory=GelSightConfig)

    def __post_init__(self):
        steps = self.substeps
        if steps < 1 or abs(steps * self.physics_dt * self.control_hz - 1.0) > 1e-6:
            raise SimError(
                f"SimConfig: control_hz={self.control_hz} x physics_dt={self.physics_dt} must give "
                "a whole number of physics steps per control step"
            )
        if self.interp_chunks < 1 or steps % self.interp_chunks:
            raise SimError(f"SimConfig: interp_chunks={self.interp_chunks} must divide {steps=}")

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.physics_dt)))

    @classmethod
    def for_size(cls, size: str = "small", **overrides) -> SimConfig:
        """Image sizes of a preset size: small (wrist 96, pads 64) or paper (224, 224)."""
        if size not in SIZES:
            raise SimError(f"unknown sim size {size!r}; expected one of {sorted(SIZES)}")
        shapes = SIZES[size]
        sizes = {"camera_size": shapes.camera_shape, "gel_size": shapes.tactile_shape}
        return cls(**{**sizes, **overrides})


@dataclass
class Grasp:
    """An object in the hand at reset: its pose in the TCP frame and the width command that holds it."""

    body: str  # a body with a freejoint
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)  # in the TCP frame (m)
    rot: np.ndarray | None = None  # 3x3 in the TCP frame; None = aligned with the TCP
    width: float = 0.0  # width command (m): below the object's width, so the pads squeeze it
    open_width: float | None = (
        None  # finger opening when the object is placed; None = command + 2 mm
    )


@dataclass
class Contact:
    """One MuJoCo contact touching a pad, as seen from the pad."""

    geom: str  # the other geom's name ("" if unnamed)
    body: str  # the other geom's body
    normal_force: float  # N, >= 0
    pos: np.ndarray  # world position (3,)


@dataclass(frozen=True)
class _NoTask:
    """The bare gripper's progress: an episode that only ends by truncation."""

    outcome: Outcome = Outcome()


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _nlerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    q1 = q1 if np.dot(q0, q1) >= 0 else -q1
    q = (1 - a) * q0 + a * q1
    return q / np.linalg.norm(q)


def wrist_camera_quat(tilt_deg: float) -> np.ndarray:
    """(4,) the wrist camera's orientation in the gripper's frame: image x along the fingers'
    opening axis, the view axis `tilt_deg` from the approach axis toward the gripper's axis."""
    t = np.deg2rad(tilt_deg)
    x, y = np.array([0.0, 1.0, 0.0]), np.array([np.cos(t), 0.0, np.sin(t)])
    R = np.stack([x, y, np.cross(x, y)], axis=1)  # columns: the camera's x, y, z
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R.flatten())
    return quat


class GelSightGripperEnv(gym.Env):
    """Floating GelSight gripper; a task is a subclass overriding the hooks below."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}
    task_name = "base"
    default_max_steps = 300  # a task's episode limit when no config is given
    wrist_fovy_deg = 90.0  # the task's wrist camera (vertical, degrees) unless the config sets one
    wrist_tilt_deg: float | None = None  # its tilt (degrees); None: gripper.xml's mount (20)
    scenario_type: type | None = None  # the task's Scenario class: what options["scenario"] takes

    def __init__(
        self,
        config: SimConfig | None = None,
        render_mode: str | None = None,
        size: str = "small",
        render: bool = True,
        max_episode_steps: int | None = None,
        camera_size: tuple[int, int] | None = None,
    ):
        """`config` wins; without it the preset `size` (wrist and pad image sizes) is used.
        `camera_size` (H, W) renders the wrist camera at another size than either gives."""
        if config is None:
            config = SimConfig.for_size(
                size, render=render, max_episode_steps=max_episode_steps or self.default_max_steps
            )
        if camera_size is not None:
            h, w = (int(v) for v in camera_size)
            if not all(CAMERA_PX[0] <= v <= CAMERA_PX[1] for v in (h, w)):
                raise SimError(
                    f"camera_size={tuple(camera_size)} must be (H, W) in {list(CAMERA_PX)} px"
                )
            config = dataclasses.replace(config, camera_size=(h, w))
        self.config = config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.config.control_hz}
        spec = mujoco.MjSpec.from_file(str(GRIPPER_XML))
        try:
            self.build_scene(spec)
            self.model = spec.compile()
        except (ValueError, KeyError) as err:
            raise SimError(f"{type(self).__name__}: the scene does not compile: {err}") from err
        self.data = mujoco.MjData(self.model)
        self._ids()
        self._apply_config()
        self._renderer: MultiCameraRenderer | None = None
        self._noise_rng = np.random.default_rng(0)
        self._step_count = 0
        self.scenario = None
        self.progress = _NoTask()  # the task's own from the first reset
        ch, cw = self.config.camera_size
        gh, gw = self.config.gel_size
        img = lambda h, w: spaces.Box(0, 255, (h, w, 3), np.uint8)  # noqa: E731
        vec = lambda n, lim: spaces.Box(-lim, lim, (n,), np.float32)  # noqa: E731
        obs = {
            schema.EEF_POS: vec(3, 5.0),  # m, far beyond any scene
            schema.EEF_ROT: vec(3, np.pi),  # axis-angle, angle in [0, pi]
            schema.GRIPPER: spaces.Box(-0.005, MAX_WIDTH + 0.005, (1,), np.float32),  # soft limits
        }
        if self.config.render:
            obs = {
                schema.CAMERA: img(ch, cw),
                schema.GEL_LEFT: img(gh, gw),
                schema.GEL_RIGHT: img(gh, gw),
                **obs,
            }
        self.observation_space = spaces.Dict(obs)
        low = np.array([-2, -2, -0.5] + [-1] * 6 + [0], np.float32)
        high = np.array([2, 2, 2] + [1] * 6 + [MAX_WIDTH], np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.gel_models = {}
        if self.config.render:
            self.gel_models = {
                s: GelSightModel(gh, gw, self.pad_size, self.config.gelsight) for s in SIDES
            }

    # ------------------------------------------------------------------ task hooks
    def build_scene(self, spec: mujoco.MjSpec) -> None:
        """Add the task's objects (bodies, geoms, materials, contacts) to the gripper's spec."""

    def sample_scenario(self, rng: np.random.Generator):
        """The scenario `reset` plays when `options` names none (the first draw from `rng`)."""
        return None

    def initial_pose(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position (3,), rotation 3x3) at reset; default 30 cm above the ground, pointing down."""
        return np.array([0.0, 0.0, 0.3]), DOWN.copy()

    def initial_width(self, rng: np.random.Generator) -> float:
        """Gripper width command at reset (m), used when `initial_grasp` returns None."""
        return 0.08

    def randomize(self, rng: np.random.Generator) -> None:
        """Set up `self.scenario` in the scene (object poses, model.body_pos of static bodies, ...).

        Called on every reset after the gripper is placed and before the settle steps; set every
        randomised quantity each time, the model is reused across episodes.
        """

    def initial_grasp(self, rng: np.random.Generator) -> Grasp | None:
        """An object already held at reset (e.g. the wiping eraser), or None."""
        return None

    def after_control_step(self) -> None:
        """The task's own effects after the physics of each control step (erase ink, break a chip)."""

    def initial_progress(self) -> Any:
        """The judge's progress at reset: any frozen value with an `outcome` (`Outcome`)."""
        return _NoTask()

    def judge_state(self) -> Any:
        """The snapshot of privileged state the judge decides on after a control step."""
        return None

    @staticmethod
    def judge(progress: Any, state: Any) -> Any:
        """Pure: the progress after one control step (its `outcome` ends the episode or not)."""
        return progress

    def task_info(self) -> dict[str, Any]:
        """Privileged task state added to info (forces, positions, progress, ...)."""
        return {}

    def task_reward(self, info: dict[str, Any]) -> float:
        return float(self.outcome.success)

    # ------------------------------------------------------------------ episode state
    @property
    def outcome(self) -> Outcome:
        """The judge's latest verdict on this episode."""
        return self.progress.outcome

    @property
    def max_steps(self) -> int:
        """Control steps before truncation (what evaluation loops read)."""
        return self.config.max_episode_steps

    # ------------------------------------------------------------------ scene
    def _ids(self) -> None:
        m = self.model
        self.gripper_body = m.body("gripper").id
        self.mocap_id = int(m.body("target").mocapid[0])
        free = m.joint("gripper_free")
        self.gripper_qadr, self.gripper_dofadr = int(free.qposadr[0]), int(free.dofadr[0])
        self.finger_qadr = {s: int(m.joint(f"{s}_finger").qposadr[0]) for s in SIDES}
        self.width_act = m.actuator("width").id
        self.pad_geom = {s: m.geom(f"{s}_gel").id for s in SIDES}
        self.depth_cam = {s: m.camera(f"{s}_gel_depth").id for s in SIDES}
        self.wrist_cam = m.camera("wrist").id
        self.pad_size = 2.0 * float(m.geom_size[self.pad_geom["left"], 0])
        # distance from the depth camera to the gel surface along its axis
        self.gel_surface_dist = float(abs(m.cam_pos[self.depth_cam["left"], 1]))

    def _apply_config(self) -> None:
        m, c = self.model, self.config
        m.opt.timestep = c.physics_dt
        m.eq("coupling").solref[:] = (c.coupling_timeconst, c.coupling_dampratio)
        m.actuator_gainprm[self.width_act, 0] = c.gripper_kp
        m.actuator_biasprm[self.width_act, 1] = -c.gripper_kp
        m.actuator_forcerange[self.width_act] = (-c.gripper_force_limit, c.gripper_force_limit)
        fovy = self.wrist_fovy_deg if c.wrist_fovy_deg is None else c.wrist_fovy_deg
        if not 0.0 < fovy < 180.0:
            raise SimError(f"SimConfig: wrist_fovy_deg={fovy} must be in (0, 180) degrees")
        m.cam_fovy[self.wrist_cam] = fovy
        tilt = self.wrist_tilt_deg if c.wrist_tilt_deg is None else c.wrist_tilt_deg
        if tilt is not None:
            if not -90.0 < tilt < 90.0:
                raise SimError(f"SimConfig: wrist_tilt_deg={tilt} must be in (-90, 90) degrees")
            m.cam_quat[self.wrist_cam] = wrist_camera_quat(tilt)
        # Scene options: the wrist camera sees groups 0-4 (not the group-5 helper sites); each
        # depth camera sees colliding geoms (groups 0, 2) and the other finger, never its own
        # finger (group 3 left, 4 right) nor visual-only geoms (group 1).
        self._wrist_opt = mujoco.MjvOption()
        self._wrist_opt.geomgroup[:] = (1, 1, 1, 1, 1, 0)
        self._wrist_opt.sitegroup[:] = 0
        self._depth_opt = {}
        for s, own in (("left", 3), ("right", 4)):
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = (1, 0, 1, 1, 1, 0)
            opt.geomgroup[own] = 0
            opt.sitegroup[:] = 0
            self._depth_opt[s] = opt

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode: `options["scenario"]` (or one drawn from the seeded generator) set up
        and settled. Without a seed, a given scenario plays with its own seed."""
        scenario = (options or {}).get("scenario")
        if scenario is not None:
            if self.scenario_type is None or not isinstance(scenario, self.scenario_type):
                expected = getattr(self.scenario_type, "__module__", "no scenario")
                raise SimError(
                    f"{type(self).__name__}.reset: options['scenario'] must be a Scenario of "
                    f"{expected}, got {type(scenario).__name__}"
                )
            if seed is None:
                seed = int(scenario.seed)
        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.scenario = scenario if scenario is not None else self.sample_scenario(rng)
        pos, R = self.initial_pose(rng)
        self._set_tcp(np.asarray(pos, float), np.asarray(R, float))
        self._set_width(self.initial_width(rng))
        self.randomize(rng)
        grasp = self.initial_grasp(rng)
        if grasp is not None:
            self._place_grasp(grasp)
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=self.config.settle_steps)
        self._noise_rng = np.random.default_rng(rng.integers(2**63))
        self._step_count = 0
        self._last_pen = None
        self.progress = self.initial_progress()
        obs = self._observation()
        return obs, self._info()

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (schema.ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise SimError(
                f"action must be 10 finite numbers [pos 3, rot6d 6, width 1]; got shape {a.shape}"
            )
        R = np.asarray(rot6d_to_matrix(a[3:9]))
        self.data.ctrl[self.width_act] = np.clip(a[9], 0.0, MAX_WIDTH)
        p0, q0 = (
            self.data.mocap_pos[self.mocap_id].copy(),
            self.data.mocap_quat[self.mocap_id].copy(),
        )
        q1 = _quat(R)
        n = self.config.interp_chunks
        for k in range(1, n + 1):
            self.data.mocap_pos[self.mocap_id] = p0 + (a[:3] - p0) * (k / n)
            self.data.mocap_quat[self.mocap_id] = _nlerp(q0, q1, k / n)
            mujoco.mj_step(self.model, self.data, nstep=self.config.substeps // n)
        self._step_count += 1
        self.after_control_step()
        obs = self._observation()
        if not self.outcome.done:
            self.progress = self.judge(self.progress, self.judge_state())
        info = self._info()
        truncated = self._step_count >= self.config.max_episode_steps
        return obs, float(self.task_reward(info)), self.outcome.terminal, truncated, info

    @property
    def last_step(self) -> bool:
        """This control step is the episode's last before truncation."""
        return self._step_count >= self.config.max_episode_steps

    def render(self):
        """rgb_array: the wrist camera at the configured size."""
        return self._renderer_().rgb(
            self.data, self.wrist_cam, self._wrist_opt, *self.config.camera_size[::-1]
        )

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ observations
    def _renderer_(self) -> MultiCameraRenderer:
        if self._renderer is None:
            w = (
                self.config.camera_size[1] + 2 * self.config.gel_size[1]
            )  # side by side, one readback
            h = max(self.config.camera_size[0], self.config.gel_size[0])
            self._renderer = MultiCameraRenderer(self.model, w, h)
        return self._renderer

    def penetration_map(self, side: str) -> np.ndarray:
        """float32 (h, w) metres by which objects pass the gel surface of `side`, clipped to >= 0."""
        gh, gw = self.config.gel_size
        depth = self._renderer_().depth(
            self.data, self.depth_cam[side], self._depth_opt[side], gw, gh
        )
        return np.maximum(self.gel_surface_dist - depth, 0.0)

    def pad_pixel(self, side: str, point) -> tuple[float, float]:
        """(column, row) where a world point projects on the `side` GelSight image (may be outside)."""
        gh, gw = self.config.gel_size
        cam = self.depth_cam[side]
        local = self.data.cam_xmat[cam].reshape(3, 3).T @ (
            np.asarray(point, float) - self.data.cam_xpos[cam]
        )
        pix = self.pad_size / gh  # metres per pixel: the orthographic view is pad_size tall
        return gw / 2 + local[0] / pix - 0.5, gh / 2 - local[1] / pix - 0.5

    def _observation(self) -> dict[str, np.ndarray]:
        pos, R = self.tcp_pose()
        obs = {
            schema.EEF_POS: pos.astype(np.float32),
            schema.EEF_ROT: np.asarray(matrix_to_axis_angle(R), dtype=np.float32),
            schema.GRIPPER: np.array([self.gripper_width()], dtype=np.float32),
        }
        self._last_pen = None
        if self.config.render:
            (ch, cw), (gh, gw) = self.config.camera_size, self.config.gel_size
            wrist, *depths = self._renderer_().views(
                self.data,
                [(self.wrist_cam, self._wrist_opt, cw, ch, "rgb")]
                + [(self.depth_cam[s], self._depth_opt[s], gw, gh, "depth") for s in SIDES],
            )
            pens = {s: np.maximum(self.gel_surface_dist - d, 0.0) for s, d in zip(SIDES, depths)}
            self._last_pen = pens
            obs[schema.CAMERA] = wrist
            obs[schema.GEL_LEFT] = self.gel_models["left"].render(pens["left"], self._noise_rng)
            obs[schema.GEL_RIGHT] = self.gel_models["right"].render(pens["right"], self._noise_rng)
        return obs

    def _info(self) -> dict[str, Any]:
        """Privileged state: per-pad normal force (N), penetration maps (m), target pose, task info,
        and the judge's outcome: `phase` and `done` always, `success` and `failure_mode` once done."""
        info: dict[str, Any] = {
            "step": self._step_count,
            "gel_left_force": self.pad_normal_force("left"),
            "gel_right_force": self.pad_normal_force("right"),
            "target_pos": self.data.mocap_pos[self.mocap_id].copy(),
        }
        if self._last_pen is not None:
            info["gel_left_penetration"] = np.clip(
                self._last_pen["left"], 0, self.config.gelsight.max_indentation
            )
            info["gel_right_penetration"] = np.clip(
                self._last_pen["right"], 0, self.config.gelsight.max_indentation
            )
        info.update(self.task_info())
        outcome = self.outcome
        info["phase"], info["done"] = outcome.phase, outcome.done
        if outcome.done:
            info["success"], info["failure_mode"] = outcome.success, outcome.failure_mode
        return info

    # ------------------------------------------------------------------ state helpers
    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual TCP position (3,) and rotation 3x3 in the world."""
        return self.data.xpos[self.gripper_body].copy(), self.data.xmat[self.gripper_body].reshape(
            3, 3
        ).copy()

    def gripper_width(self) -> float:
        """Gap between the two gel surfaces (m)."""
        return float(sum(self.data.qpos[self.finger_qadr[s]] for s in SIDES))

    def body_id(self, name: str) -> int:
        try:
            return self.model.body(name).id
        except KeyError:
            raise SimError(f"{type(self).__name__}: no body named {name!r} in the scene") from None

    def geom_id(self, name: str) -> int:
        try:
            return self.model.geom(name).id
        except KeyError:
            raise SimError(f"{type(self).__name__}: no geom named {name!r} in the scene") from None

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        b = self.body_id(name)
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def set_free_body_pose(self, name: str, pos, R=None) -> None:
        """Place a body with a freejoint (world pose) and zero its velocity."""
        b = self.body_id(name)
        j = self.model.body_jntadr[b]
        if j < 0 or self.model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            raise SimError(
                f"{type(self).__name__}: body {name!r} has no freejoint; move it via model.body_pos"
            )
        qa, va = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j]
        self.data.qpos[qa : qa + 3] = pos
        self.data.qpos[qa + 3 : qa + 7] = _quat(np.eye(3) if R is None else np.asarray(R, float))
        self.data.qvel[va : va + 6] = 0.0

    def _set_tcp(self, pos: np.ndarray, R: np.ndarray) -> None:
        q = _quat(R)
        a = self.gripper_qadr
        self.data.qpos[a : a + 3], self.data.qpos[a + 3 : a + 7] = pos, q
        self.data.qvel[self.gripper_dofadr : self.gripper_dofadr + 6] = 0.0
        self.data.mocap_pos[self.mocap_id], self.data.mocap_quat[self.mocap_id] = pos, q

    def _set_width(self, width: float, opening: float | None = None) -> None:
        self.data.ctrl[self.width_act] = np.clip(width, 0.0, MAX_WIDTH)
        half = np.clip(width if opening is None else opening, 0.0, MAX_WIDTH) / 2
        for s in SIDES:
            self.data.qpos[self.finger_qadr[s]] = half

    def _place_grasp(self, g: Grasp) -> None:
        pos, R = self._tcp_from_qpos()  # xpos is stale before mj_forward
        Rg = np.eye(3) if g.rot is None else np.asarray(g.rot, float)
        self.set_free_body_pose(g.body, pos + R @ np.asarray(g.pos, float), R @ Rg)
        self._set_width(g.width, g.width + 0.002 if g.open_width is None else g.open_width)

    def _tcp_from_qpos(self) -> tuple[np.ndarray, np.ndarray]:
        a = self.gripper_qadr
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self.data.qpos[a + 3 : a + 7])
        return self.data.qpos[a : a + 3].copy(), R.reshape(3, 3)

    # ------------------------------------------------------------------ contacts (privileged)
    def contacts_of_geom(self, geom: int) -> list[Contact]:
        """Every active contact involving `geom`, with its normal force."""
        m, d = self.model, self.data
        out, f6 = [], np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            if geom not in (c.geom1, c.geom2) or c.efc_address < 0:
                continue
            other = c.geom2 if c.geom1 == geom else c.geom1
            mujoco.mj_contactForce(m, d, i, f6)
            out.append(
                Contact(
                    geom=m.geom(other).name,
                    body=m.body(m.geom_bodyid[other]).name,
                    normal_force=float(max(f6[0], 0.0)),
                    pos=c.pos.copy(),
                )
            )
        return out

    def pad_contacts(self, side: str) -> list[Contact]:
        """Contacts on the `side` ("left"/"right") gel pad."""
        return self.contacts_of_geom(self.pad_geom[side])

    def pad_normal_force(self, side: str, bodies: tuple[str, ...] | None = None) -> float:
        """Total normal force (N) on a pad, optionally only from the named bodies."""
        return sum(
            c.normal_force for c in self.pad_contacts(side) if bodies is None or c.body in bodies
        )

    def contact_force(self, body_a: str, body_b: str) -> float:
        """Total normal force (N) between two bodies (any of their geoms)."""
        m, d = self.model, self.data
        a, b = self.body_id(body_a), self.body_id(body_b)
        total, f6 = 0.0, np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            pair = {m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]}
            if pair == {a, b} and c.efc_address >= 0:
                mujoco.mj_contactForce(m, d, i, f6)
                total += max(f6[0], 0.0)
        return float(total)
