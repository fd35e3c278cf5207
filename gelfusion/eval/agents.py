"""What an evaluation rolls out: anything with `reset()` and `plan(history, info) -> (n, 10)`.

A trained policy (`PolicyAgent`), the task's scripted expert (`ExpertAgent`, re-plans every step)
or a policy that never moves (`HoldAgent`); `AgentSpec` names one of them in a form that can be
sent to worker processes and written into results.json.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from gelfusion import schema
from gelfusion.config import ExperimentConfig, wrist_render_size
from gelfusion.data.transforms import stack_observations
from gelfusion.errors import ConfigError
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.hardware.schedule import ActionSchedule
from gelfusion.models.chunk_selection import select_chunk
from gelfusion.models.policy import CONFIG_FILE, GelFusionPolicy
from gelfusion.sim.tasks import expert_class
from gelfusion.structured import Source, build, read_yaml

AGENT_KINDS = ("policy", "expert", "expert_vision", "hold")


class Agent(Protocol):
    history: int  # observation frames the agent needs

    def reset(self) -> None: ...

    def plan(self, history: list[dict], info: dict) -> np.ndarray: ...


def hold_action(obs: dict) -> np.ndarray:
    """The 10-D action that holds the current pose and gripper width."""
    rot6d = axis_angle_to_rot6d(np.asarray(obs[schema.EEF_ROT], dtype=np.float64))
    return np.concatenate([obs[schema.EEF_POS], rot6d, np.atleast_1d(obs[schema.GRIPPER])]).astype(
        np.float32
    )


class HoldAgent:
    """A policy that never moves: it commands the first observed pose forever."""

    history = 1

    def __init__(self):
        self._action = None

    def reset(self) -> None:
        self._action = None

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        if self._action is None:
            self._action = hold_action(history[-1])
        return self._action[None]


class ExpertAgent:
    """The task's scripted expert as an agent (privileged state, re-plans every step)."""

    history = 1

    def __init__(self, task: str, env, privileged_contact: bool = True, seed: int = 0):
        self.env = env
        self.expert = expert_class(task)(privileged_contact=privileged_contact, seed=seed)

    def reset(self) -> None:
        self.expert.reset(self.env)

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        return np.asarray(self.expert.act(history[-1], info), dtype=np.float32)[None]


class PolicyAgent:
    """A trained policy in the deployment loop: stack the last T observations exactly as the
    dataset does in evaluation mode, predict a 16-step chunk, execute its first `n_action_steps`.

    With `temporal_ensemble` (ACT's temporal ensembling, a decay >= 0) it predicts a chunk at
    every step and executes one action: the weighted mean of what every chunk still covering
    this step predicted for it, weights exp(-decay * k), k = 0 for the oldest. It is the robot
    loop's `ActionSchedule` run on the control steps, so sim and robot execute chunks alike.

    With `samples` K > 1 it draws K chunks per prediction and executes the one nearest the others
    and the previous chunk's remaining plan (`chunk_selection.select_chunk`).
    """

    def __init__(
        self,
        policy,
        n_action_steps: int = 6,
        seed: int = 0,
        crop_ratio: float = 0.95,
        num_inference_steps: int | None = None,
        temporal_ensemble: float | None = None,
        samples: int = 1,
    ):
        self.policy = policy.eval()
        self.samples = samples
        self.n_action_steps = n_action_steps
        self.temporal_ensemble = temporal_ensemble
        self.seed = seed
        self.crop_ratio = crop_ratio
        self.num_inference_steps = num_inference_steps
        shapes = policy.expected_shapes()
        self.image_sizes = {k: tuple(s[-2:]) for k, s in shapes.items() if k in schema.IMAGE_KEYS}
        self.lowdim_keys = [k for k in shapes if k not in schema.IMAGE_KEYS]
        cfg = policy.config
        self.history = max(cfg.n_obs_steps, cfg.tactile_obs_steps) * cfg.obs_stride
        if not 1 <= n_action_steps <= cfg.action_horizon:
            raise ConfigError(
                f"n_action_steps={n_action_steps} must be in [1, {cfg.action_horizon}]"
            )
        if samples < 1:
            raise ConfigError(f"samples={samples}: expected >= 1 chunks per prediction")
        if temporal_ensemble is not None:
            if samples != 1:
                raise ConfigError(
                    f"samples={samples} with temporal_ensemble: the ensemble averages every "
                    "chunk it predicts, there is none to choose (expected samples=1)"
                )
            if not (math.isfinite(temporal_ensemble) and temporal_ensemble >= 0):
                raise ConfigError(f"temporal_ensemble={temporal_ensemble}: expected a decay >= 0")
            if n_action_steps != 1:
                raise ConfigError(
                    f"temporal_ensemble executes one action per chunk; got n_action_steps="
                    f"{n_action_steps} (expected 1)"
                )
        self._schedule: ActionSchedule | None = None
        self._step = 0
        self._generator = torch.Generator().manual_seed(seed)
        self.last_attention = None
        self._planned: np.ndarray | None = None  # the chosen chunk's steps not executed yet

    @classmethod
    def from_pretrained(cls, path, **kwargs) -> PolicyAgent:
        policy = GelFusionPolicy.from_pretrained(path)
        kwargs.setdefault("crop_ratio", exported_config(path).data.crop_ratio)
        return cls(policy, **kwargs)

    def reset(self) -> None:
        self.policy.reset()
        self._generator = torch.Generator().manual_seed(self.seed)
        self.last_attention = None
        self._planned = None
        self._step = 0
        if self.temporal_ensemble is not None:  # one time unit per control step
            self._schedule = ActionSchedule(
                1.0, ensemble=True, ensemble_decay=self.temporal_ensemble
            )

    def observation(self, history: list[dict]) -> dict:
        """The policy's batched observation (1, T, ...) of raw per-step observations."""
        cfg = self.policy.config
        return stack_observations(
            history,
            self.image_sizes,
            self.lowdim_keys,
            n_obs_steps=cfg.n_obs_steps,
            tactile_obs_steps=cfg.tactile_obs_steps,
            obs_stride=cfg.obs_stride,
            crop_ratio=self.crop_ratio,
        )

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        actions = self.policy.sample_actions(
            self.observation(history),
            self.samples,
            generator=self._generator,
            num_inference_steps=self.num_inference_steps,
        )
        w = self.policy.last_attention_weights
        self.last_attention = None if w is None else w[0].float().cpu().numpy()
        candidates = actions[0].float().cpu().numpy()  # (K, H, 10)
        chunk = candidates[select_chunk(candidates, self._planned)]  # (H, 10)
        if self._schedule is None:
            self._planned = chunk[self.n_action_steps :]
            return chunk[: self.n_action_steps]
        now = float(self._step)
        self._step += 1
        self._schedule.add_chunk(now, chunk, arrival=now)
        cmd = self._schedule.sample(now)
        action = np.concatenate([cmd.pos, axis_angle_to_rot6d(cmd.rotvec), [cmd.gripper_width]])
        return action[None].astype(np.float32)


def exported_config(path: str | Path) -> ExperimentConfig:
    """The experiment config saved beside an exported policy: its size, crop ratio, ... (the
    defaults where the policy was saved without one)."""
    file = Path(path) / CONFIG_FILE
    values = {k: v for k, v in read_yaml(file, "policy config").items() if k != "policy"}
    return build(ExperimentConfig, Source(str(file), values), label=str(file))


@dataclass(frozen=True)
class AgentSpec:
    """Which agent to evaluate, picklable for worker processes and saved in results.json."""

    kind: str = "policy"  # one of AGENT_KINDS: expert = privileged contact, expert_vision = not
    policy: str | None = None  # exported policy directory (kind 'policy')
    n_action_steps: int = 6  # actions executed per predicted chunk (kind 'policy')
    num_inference_steps: int | None = None  # DDIM steps; None = the policy's (kind 'policy')
    temporal_ensemble: float | None = None  # ACT's decay; None = receding horizon (kind 'policy')
    samples: int = 1  # chunks drawn per prediction, the agreed one executed (kind 'policy')
    seed: int = 0  # diffusion noise (policy) or the expert's randomness

    def __post_init__(self):
        if self.kind not in AGENT_KINDS:
            raise ConfigError(
                f"agent kind {self.kind!r} unknown; expected one of {', '.join(AGENT_KINDS)}"
            )
        if self.kind == "policy" and not self.policy:
            raise ConfigError("an agent of kind 'policy' needs the exported policy directory")

    def camera_size(self, size: str) -> tuple[int, int] | None:
        """The wrist camera's render size for this agent at `size` (`wrist_render_size`): a
        policy's input where it is larger than the size's; None for the size's own."""
        if self.kind != "policy":
            return None
        policy = read_yaml(Path(self.policy) / CONFIG_FILE, "policy config")["policy"]
        return wrist_render_size(size, policy["camera_shape"])

    def build(self, task: str, env) -> Agent:
        """The agent, for `env` (an env of `task`)."""
        if self.kind == "policy":
            return PolicyAgent.from_pretrained(
                self.policy,
                n_action_steps=self.n_action_steps,
                seed=self.seed,
                num_inference_steps=self.num_inference_steps,
                temporal_ensemble=self.temporal_ensemble,
                samples=self.samples,
            )
        if self.kind == "hold":
            return HoldAgent()
        privileged = self.kind == "expert"
        return ExpertAgent(task, env.unwrapped, privileged_contact=privileged, seed=self.seed)
