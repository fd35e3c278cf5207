"""The chip-picking env: the chip resized per scenario, cracked past BREAK_FORCE, judged each step.

Chips vary in size and stiffness between episodes, so no fixed gripper width gives the target
grip force: the size is visible to the wrist camera, the stiffness is not. The grip force shows
in the GelSight images: the binarized background residual (`gelfusion.tactile.force_proxy`)
grows with force the same way for every chip. Past BREAK_FORCE on a pad the chip breaks (it
darkens and its halves give way).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from gelfusion import tactile
from gelfusion.errors import SimError
from gelfusion.sim.env import DOWN, GelSightGripperEnv
from gelfusion.sim.tasks.chip_pick import judge as chip_judge
from gelfusion.sim.tasks.chip_pick import scene
from gelfusion.sim.tasks.chip_pick.judge import (
    BREAK_FORCE,
    DEMO_FORCE_PROXY,
    REST_Z,
    TARGET_FORCE,
    ChipProgress,
    ChipState,
)
from gelfusion.sim.tasks.chip_pick.scenarios import SADDLE_RANGE, Scenario, sample_scenario
from gelfusion.sim.tasks.chip_pick.scene import (
    APPROACH_HEIGHT,
    BROKEN_RGBA,
    CAP_NOMINAL,
    CELLS,
    CHIP_BODIES,
    CHIP_RGBA,
    CHIP_THICKNESS,
    CHIP_XY,
    FACETS_U,
    FACETS_V,
    GEL_STIFFNESS,
    quat_z_to,
)

MAX_STEPS = 150


class ChipPickEnv(GelSightGripperEnv):
    """Fragile chip picking on the GelSight gripper; `reset(options={"scenario": sc})` plays `sc`."""

    task_name = "chip_pick"
    default_max_steps = MAX_STEPS
    scenario_type = Scenario
    judge = staticmethod(chip_judge.judge)

    def __init__(self, demo_force_proxy: float | None = None, **kwargs):
        super().__init__(**kwargs)
        gel_width = self.config.gel_size[1]
        if demo_force_proxy is None and self.config.render and gel_width not in DEMO_FORCE_PROXY:
            raise SimError(
                f"ChipPickEnv: no demonstration force proxy for {gel_width} px GelSight images "
                f"(known: {sorted(DEMO_FORCE_PROXY)}); measure it with `python -m "
                "gelfusion.sim.tasks.chip_pick.calibrate --calibrate` and pass demo_force_proxy="
            )
        self._demo_proxy = (
            demo_force_proxy
            if demo_force_proxy is not None
            else DEMO_FORCE_PROXY.get(gel_width, 1.0)
        )
        m = self.model
        self.chip_body = self.body_id("chip")
        self.flex_joint = m.joint("chip_flex").id
        self.facet_geoms = [self.geom_id(f"chip_facet{i}") for i in range(len(CELLS))]
        self.cap_geoms = (self.geom_id("chip_end_a"), self.geom_id("chip_end_b"))
        self.core_geom = self.geom_id("chip_core")
        # MuJoCo recentres meshes at compile time (geom_pos/quat absorb the offset): keep it
        self._cap_pos0 = [m.geom_pos[g].copy() for g in self.cap_geoms]
        self.chip_broken = False
        self._proxy = 0.0

    # --- hooks
    def build_scene(self, spec: mujoco.MjSpec) -> None:
        scene.build(spec)

    def sample_scenario(self, rng: np.random.Generator) -> Scenario:
        return sample_scenario(rng, seed=int(rng.integers(2**31)))

    def chip_rest_z(self, scenario: Scenario | None = None) -> float:
        """Height of the chip's ends (the grasp height of the TCP) as it rests on its holder."""
        sc = scenario or self.scenario
        return REST_Z + sc.saddle

    def initial_pose(self, rng: np.random.Generator):
        # the same start for every chip: above the highest possible one
        return np.array([*CHIP_XY, REST_Z + SADDLE_RANGE[1] + APPROACH_HEIGHT]), DOWN.copy()

    def initial_width(self, rng: np.random.Generator) -> float:
        return 0.08

    def randomize(self, rng: np.random.Generator) -> None:
        self._apply_chip(self.scenario)
        self.set_free_body_pose("chip", np.array([CHIP_XY[0], CHIP_XY[1], REST_Z]))
        self.data.qpos[self.model.jnt_qposadr[self.flex_joint]] = 0.0
        self.chip_broken = False

    def _apply_chip(self, sc: Scenario) -> None:
        """Resize and recolour the chip in place (the model is reused across episodes)."""
        m = self.model
        a, b, h = sc.length / 2 - 0.001, sc.width / 2, sc.saddle
        du, dv = 2.0 / FACETS_U, 2.0 / FACETS_V
        for g, (u, v, _, _) in zip(self.facet_geoms, CELLS):
            m.geom_sameframe[g] = 0  # the pose below is used (see chip_xml)
            m.geom_pos[g] = (b * v, a * u, h * (u * u - v * v))
            m.geom_size[g] = (0.55 * b * dv, 0.55 * a * du, CHIP_THICKNESS / 2)
            n = np.array([2 * h * v / b, -2 * h * u / a, 1.0])
            m.geom_quat[g] = quat_z_to(n / np.linalg.norm(n))
            m.geom_rgba[g] = CHIP_RGBA
        for g, sign, p0 in zip(self.cap_geoms, (-1, 1), self._cap_pos0):
            m.geom_pos[g] = p0 + (0.0, sign * (sc.length / 2 - CAP_NOMINAL[0]), h - CAP_NOMINAL[1])
            m.geom_rgba[g] = CHIP_RGBA
        m.geom_rgba[self.core_geom] = CHIP_RGBA
        m.jnt_stiffness[self.flex_joint] = sc.stiffness

    def grasp_compliance(self) -> float:
        """m/N: width command below the chip's length per newton of grip, without the chip's own
        1/stiffness: the width servo and both gel contacts in series. A fit on privileged grasps
        gives 1.884 mm/N and slope 1.00 on 1/k, against 1.879 mm/N from this formula (kp 2000)."""
        return 1.0 / self.config.gripper_kp + 2.0 / GEL_STIFFNESS

    def demo_proxy(self) -> float:
        """The demonstrations' mean force proxy for this env's GelSight image size."""
        return float(self._demo_proxy)

    def _observation(self):
        obs = super()._observation()
        if self.config.render:
            proxies = [
                float(tactile.force_proxy(obs[f"gel_{s}_rgb"], self.gel_models[s].background))
                for s in ("left", "right")
            ]
            self._proxy = float(np.mean(proxies))
        else:  # no images: the proxy is replaced by the force relative to the demonstrations' target
            self._proxy = float(np.mean(self.chip_forces())) / TARGET_FORCE * self.demo_proxy()
        return obs

    def chip_forces(self) -> tuple[float, float]:
        """Normal force (N) of the chip on the left and right pads."""
        return tuple(self.pad_normal_force(s, CHIP_BODIES) for s in ("left", "right"))

    def after_control_step(self) -> None:
        if self.chip_broken:
            return
        if max(self.chip_forces()) > BREAK_FORCE:
            self.break_chip()

    def break_chip(self) -> None:
        """The chip cracks: it darkens and its halves give way (the spring almost vanishes)."""
        m = self.model
        for g in (*self.facet_geoms, *self.cap_geoms, self.core_geom):
            m.geom_rgba[g] = BROKEN_RGBA
        m.jnt_stiffness[self.flex_joint] = 0.02 * self.scenario.stiffness
        self.chip_broken = True

    # --- judge
    def initial_progress(self) -> ChipProgress:
        return ChipProgress(length=self.scenario.length, demo_proxy=self.demo_proxy())

    def chip_speed(self) -> float:
        adr = self.model.jnt_dofadr[self.model.body_jntadr[self.chip_body]]
        return float(np.linalg.norm(self.data.qvel[adr:][:3]))

    def judge_state(self) -> ChipState:
        return ChipState(
            forces=self.chip_forces(),
            proxy=self._proxy,
            chip_pos=self.data.xpos[self.chip_body].copy(),
            chip_speed=self.chip_speed(),
            width_cmd=float(self.data.ctrl[self.width_act]),
            broken=self.chip_broken,
            last_step=self.last_step,
        )

    def task_info(self) -> dict[str, Any]:
        p = self.progress
        forces = self.chip_forces()
        return {
            "scenario": self.scenario.to_dict(),
            "chip_force_left": forces[0],
            "chip_force_right": forces[1],
            "chip_pos": self.data.xpos[self.chip_body].copy(),
            "chip_broken": p.broken,
            "chip_lifted": p.lifted,
            "force_proxy": self._proxy,
            "peak_force_proxy": p.peak_proxy,
            "peak_force": p.peak_force,
            "relative_force": p.relative_force(),
        }
