"""GelFusionConfig: a gelfusion preset (name, size, dotted overrides) as a LeRobot policy config.

The network comes from `gelfusion.config.load_preset`, so `--policy.preset=no_dynamic` trains the
same variant as `gelfusion train --preset no_dynamic`. The observation window LeRobot loads is the
preset's (T_o frames `obs_stride` apart; the longer T_t for the gel images of long-horizon presets)
and the action chunk is its 16 actions starting at the current frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PreTrainedConfig
from lerobot.optim import AdamWConfig, DiffuserSchedulerConfig

from gelfusion.config import ExperimentConfig, load_preset
from gelfusion.schema import ACTION_DIM

STATE_DIM = 7  # eef position 3, axis-angle 3, gripper width 1 (gelfusion export's layout)


@PreTrainedConfig.register_subclass("gelfusion")
@dataclass
class GelFusionConfig(PreTrainedConfig):
    """LeRobot's view of a gelfusion preset; everything about the network lives in the preset."""

    preset: str = "gelfusion"  # gelfusion preset name (gelfusion/presets/*.yaml)
    size: str = "small"  # 'small' (CPU) | 'paper'
    overrides: list[str] = field(default_factory=list)  # gelfusion dotted overrides
    n_obs_steps: int = 2  # set from the preset (T_o); LeRobot reads it
    n_action_steps: int = 8  # actions executed per predicted chunk in select_action
    camera_key: str = "observation.images.wrist"
    gel_left_key: str = "observation.images.gel_left"
    gel_right_key: str = "observation.images.gel_right"
    state_key: str = "observation.state"  # (7): eef pos, eef axis-angle, gripper width

    def __post_init__(self):
        super().__post_init__()
        policy = self.experiment().policy  # validates preset, size and overrides
        if policy.use_contact:
            raise ValueError(
                "policy.use_contact is not trained through LeRobot (its no-contact GelSight "
                "background is fitted by `gelfusion train`): drop the override"
            )
        self.n_obs_steps = policy.n_obs_steps
        if not 1 <= self.n_action_steps <= policy.action_horizon:
            raise ValueError(
                f"n_action_steps={self.n_action_steps} must be in [1, {policy.action_horizon}]"
            )

    def experiment(self) -> ExperimentConfig:
        """The resolved gelfusion config (preset + size + overrides)."""
        return load_preset(self.preset, self.size, list(self.overrides))

    @property
    def observation_delta_indices(self) -> list[int]:
        p = self.experiment().policy
        steps = max(p.n_obs_steps, p.tactile_obs_steps if p.uses_tactile_images else 1)
        return [-p.obs_stride * i for i in range(steps - 1, -1, -1)]

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.experiment().policy.action_horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        t = self.experiment().train
        return AdamWConfig(
            lr=t.lr,
            betas=tuple(t.betas),
            eps=t.eps,
            weight_decay=t.weight_decay,
            grad_clip_norm=t.grad_clip or 1e9,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        t = self.experiment().train
        name = "cosine" if t.lr_schedule == "cosine" else "constant_with_warmup"
        return DiffuserSchedulerConfig(name=name, num_warmup_steps=t.warmup_steps)

    def required_keys(self) -> list[str]:
        """The LeRobot features the preset reads."""
        keys = [self.camera_key, self.state_key]
        if self.experiment().policy.uses_tactile_images:
            keys += [self.gel_left_key, self.gel_right_key]
        return keys

    def validate_features(self) -> None:
        """ValueError naming the first feature the preset needs that the dataset lacks."""
        have = dict(self.input_features or {})
        for key in self.required_keys():
            if key not in have:
                raise ValueError(
                    f"gelfusion preset {self.preset!r} needs the feature {key!r}; the dataset has "
                    f"{', '.join(sorted(have)) or 'none'} (set --policy.{self._field_of(key)}=...)"
                )
            want = FeatureType.STATE if key == self.state_key else FeatureType.VISUAL
            if have[key].type is not want:
                raise ValueError(
                    f"{key!r} is {have[key].type.name}, gelfusion reads it as {want.name}"
                )
        if tuple(have[self.state_key].shape) != (STATE_DIM,):
            raise ValueError(
                f"{self.state_key!r} has shape {tuple(have[self.state_key].shape)}; gelfusion reads "
                f"({STATE_DIM},): eef position, axis-angle rotation, gripper width"
            )
        action = (self.output_features or {}).get("action")
        if action is None or tuple(action.shape) != (ACTION_DIM,):
            shape = None if action is None else tuple(action.shape)
            raise ValueError(
                f"'action' has shape {shape}; gelfusion predicts ({ACTION_DIM},): target position, "
                "6D rotation, gripper width (gelfusion export writes it)"
            )

    def _field_of(self, key: str) -> str:
        for name in ("camera_key", "gel_left_key", "gel_right_key", "state_key"):
            if getattr(self, name) == key:
                return name
        return "camera_key"
