"""GelFusionPolicy: observations -> condition (Fig. 3) -> DDIM denoising of a 16-step action chunk.

Condition = concat(F_fusion, F_dyn, [F_con,] [proprioception]): F_v from the wrist ViT (CLS per
frame), F_T^l / F_T^r from the GelSight encoders, fused by the configured fusion; F_dyn from
`gelfusion.tactile.dynamic_features`; the optional contact channel F_con (beyond the paper) from
`gelfusion.tactile.contact_geometry` against a no-contact gel fitted on the training data.
Pre/post-processing (UMI-relative poses, 6D rotations, normalisation) happens inside, so
`predict_action` takes and returns real units, LeRobot style.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

from gelfusion import geometry
from gelfusion.config import PolicyConfig, policy_config_from_dict, to_dict
from gelfusion.errors import CheckpointError, ConfigError, ObservationError
from gelfusion.models.fusion import build_fusion
from gelfusion.models.normalizer import Normalizer, symexp, symlog
from gelfusion.models.tactile_encoder import TactileEncoder
from gelfusion.models.unet import ConditionalUnet1D
from gelfusion.models.vision_encoder import VisionEncoder
from gelfusion.schema import (
    ACTION,
    ACTION_DIM,
    CAMERA,
    EEF_POS,
    EEF_ROT,
    GEL_LEFT,
    GEL_RIGHT,
    GRIPPER,
)
from gelfusion.tactile import contact_geometry, dynamic_features

WEIGHTS_FILE = "model.safetensors"
FEATURES = ":features"  # obs[key + FEATURES]: (B, T, frame_dim) precomputed by frozen encoders
DYNAMIC = ":dynamic"  # obs[key + DYNAMIC]: (B, T_t - 1, 2) precomputed F_dyn of a GelSight
CONTACT = ":contact"  # obs[key + CONTACT]: (B, T_t, 3) precomputed F_con of a GelSight
MIN_CONTACT_STD = 1e-3  # the smallest spread `contact_standardize` divides by
CONFIG_FILE = "config.json"
ROT6D = slice(3, 9)  # the 6D rotation inside a 10D pose: normalised as identity


def full_precision(device: torch.device):
    """A region where autocast is off (geometry, thresholds, normalisation stay fp32)."""
    return torch.autocast(device.type, enabled=False)


def make_scheduler(config: PolicyConfig):
    """The diffusers noise scheduler the config names (UMI's DDIM settings by default)."""
    from diffusers import DDIMScheduler, DDPMScheduler

    d = config.diffusion
    common = dict(
        num_train_timesteps=d.num_train_timesteps,
        beta_schedule=d.beta_schedule,
        clip_sample=d.clip_sample,
        prediction_type=d.prediction_type,
    )
    if d.scheduler == "ddim":
        return DDIMScheduler(**common, set_alpha_to_one=True, steps_offset=0)
    return DDPMScheduler(**common, variance_type="fixed_small")


CONSTANT_ACTION_SPAN = 2e-4  # m: the range a never-varying action dimension is mapped onto


class ActionReference(NamedTuple):
    """What model-space actions are relative to: the last observed pose and gripper width."""

    pose: torch.Tensor  # (B, 4, 4)
    width: torch.Tensor  # (B, 1) m, measured between the gel surfaces


class GelFusionPolicy(nn.Module):
    """The visuotactile diffusion policy; every paper variant is a `PolicyConfig`, not a subclass."""

    def __init__(self, config: PolicyConfig, load_pretrained: bool = True):
        super().__init__()
        self.config = config
        c = config
        self.vision = VisionEncoder(c.vision, c.camera_shape, load_pretrained)
        feature_dim = self.vision.frame_dim * c.n_obs_steps  # dim(F_v)
        self.feature_dim = feature_dim
        self.fusion = build_fusion(c.fusion.type, feature_dim, c.fusion.num_heads, c.fusion.dropout)
        if self.fusion is not None:

            def tactile():
                return TactileEncoder(
                    c.tactile, c.tactile_shape, c.tactile_obs_steps, feature_dim, load_pretrained
                )

            self.tactile_left, self.tactile_right = tactile(), tactile()
        fused_dim = self.fusion.out_dim if self.fusion is not None else feature_dim
        self.dynamic_dim = 2 * 2 * (c.tactile_obs_steps - 1) if c.use_dynamic else 0
        self.contact_dim = 2 * 3 * c.tactile_obs_steps if c.use_contact else 0
        if c.use_contact:  # the no-contact gel of each sensor (3, H, W) in [0, 1]; fitted on data
            self.register_buffer("contact_background", torch.zeros(2, 3, *c.tactile_shape))
            self.register_buffer("contact_fitted", torch.zeros(1))
            if c.contact_standardize:  # per pad: F_con's (area, u, v) mean and spread
                self.register_buffer("contact_mean", torch.zeros(2, 3))
                self.register_buffer("contact_std", torch.ones(2, 3))
        self.proprio_dim = c.n_obs_steps * ACTION_DIM if c.use_proprio else 0  # 10D per step
        self.cond_dim = fused_dim + self.dynamic_dim + self.contact_dim + self.proprio_dim
        u = c.unet
        self.unet = ConditionalUnet1D(
            ACTION_DIM, self.cond_dim, u.down_dims, u.kernel_size, u.n_groups, u.step_embed_dim
        )
        self.normalizer = Normalizer({"proprio": ACTION_DIM, ACTION: ACTION_DIM})
        self.scheduler = make_scheduler(c)
        self.last_attention_weights: torch.Tensor | None = None
        self.encoder_report: dict | None = None  # the pretraining report of `config.encoders`
        if c.encoders and load_pretrained:  # a checkpoint restore brings its own weights
            from gelfusion.models.encoder_file import load_encoders

            self.encoder_report = load_encoders(self, c.encoders)
        if c.freeze_encoders:
            for module in self.frozen_modules():
                module.requires_grad_(False)
        # Set by `optimize_for_inference` (gelfusion.models.fast): frame cache, compiled UNet.
        self.frame_cache = None
        self.film_cache = None
        self.unet_forward = None
        self.inference_precision = "fp32"

    # ------------------------------------------------------------------ observation handling

    def expected_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-key shape of one observation, without the batch axis."""
        c = self.config
        shapes = {CAMERA: (c.n_obs_steps, 3, *c.camera_shape)}
        if c.uses_tactile_images:
            for key in (GEL_LEFT, GEL_RIGHT):
                shapes[key] = (c.tactile_obs_steps, 3, *c.tactile_shape)
        shapes.update({EEF_POS: (c.n_obs_steps, 3), EEF_ROT: (c.n_obs_steps, 3)})
        shapes[GRIPPER] = (c.n_obs_steps, 1)
        return shapes

    def validate_obs(self, obs: dict[str, torch.Tensor]) -> None:
        """ObservationError naming the first missing/misshapen key (extra keys are ignored)."""
        batch = None
        for key, shape in self.expected_shapes().items():
            if key not in obs:
                raise ObservationError(
                    f"observation lacks {key!r} (expected (B, {', '.join(map(str, shape))}))"
                )
            got = tuple(obs[key].shape)
            if got[1:] != shape or (batch is not None and got[0] != batch):
                expected = ", ".join(map(str, ((batch or "B"), *shape)))
                raise ObservationError(
                    f"observation {key!r}: expected shape ({expected}), got {got}"
                )
            if not torch.is_floating_point(obs[key]):
                raise ObservationError(f"observation {key!r}: expected float, got {obs[key].dtype}")
            batch = got[0]

    def _poses(self, obs) -> tuple[torch.Tensor, ActionReference]:
        """-> (proprio (B, T_o, 10) in model space, the last observed pose and gripper width)."""
        T = geometry.pose_to_matrix(obs[EEF_POS].float(), obs[EEF_ROT].float())  # (B, T_o, 4, 4)
        width = obs[GRIPPER].float()  # (B, T_o, 1)
        reference = ActionReference(T[:, -1], width[:, -1])  # (B, 4, 4), (B, 1)
        if (self.config.proprio_mode or self.config.action_mode) == "relative":
            T = geometry.relative_transform(T, reference.pose[:, None])
        return geometry.matrix_to_pose10(T, width), reference

    def _actions_to_model(self, action: torch.Tensor, reference: ActionReference) -> torch.Tensor:
        """Absolute (B, H, 10) -> model space: the pose relative to the last observed one in
        'relative' action_mode (its translation companded by `position_symlog`; with
        `action_height=absolute` the world-frame xy displacement and the world height instead),
        the width minus the last measured one in 'relative' gripper_mode."""
        c = self.config
        if c.action_mode == "relative":
            T, gripper = geometry.pose10_to_matrix(action)
            relative = geometry.matrix_to_pose10(
                geometry.relative_transform(T, reference.pose[:, None]), gripper
            )
            if c.action_height == "absolute":
                shift = T[..., :2, 3] - reference.pose[:, None, :2, 3]  # (B, H, 2) world xy
                position = torch.cat([symlog(shift, c.position_symlog), T[..., 2:3, 3]], -1)
            else:
                position = symlog(relative[..., :3], c.position_symlog)
            rotation = relative[..., 3:9]
            if c.action_rotation == "absolute":
                rotation = geometry.matrix_to_rot6d(T[..., :3, :3])  # (B, H, 6) world
            action = torch.cat([position, rotation, relative[..., 9:]], -1)
        if c.gripper_mode == "relative":
            squeeze = action[..., 9:] - reference.width[:, None]
            action = torch.cat([action[..., :9], symlog(squeeze, c.gripper_symlog)], -1)
        return action

    def _actions_from_model(self, action: torch.Tensor, reference: ActionReference) -> torch.Tensor:
        """Inverse of `_actions_to_model`; the 6D rotation is re-orthonormalised either way."""
        c = self.config
        if c.gripper_mode == "relative":
            squeeze = symexp(action[..., 9:], c.gripper_symlog)
            action = torch.cat([action[..., :9], squeeze + reference.width[:, None]], -1)
        world_position = None
        if c.action_mode == "relative" and c.action_height == "absolute":
            shift = symexp(action[..., :2], c.position_symlog)  # (B, H, 2)
            world_position = torch.cat(
                [shift + reference.pose[:, None, :2, 3], action[..., 2:3]], -1
            )  # (B, H, 3)
            action = torch.cat([torch.zeros_like(action[..., :3]), action[..., 3:]], -1)
        elif c.action_mode == "relative":
            position = symexp(action[..., :3], c.position_symlog)
            action = torch.cat([position, action[..., 3:]], -1)
        T, gripper = geometry.pose10_to_matrix(action)
        if c.action_mode == "relative":
            world_rotation = T[..., :3, :3] if c.action_rotation == "absolute" else None
            T = geometry.absolute_transform(T, reference.pose[:, None])
            if world_rotation is not None:  # the position composes with the reference's rotation
                T = torch.cat([torch.cat([world_rotation, T[..., :3, 3:]], -1), T[..., 3:, :]], -2)
        pose = geometry.matrix_to_pose10(T, gripper)
        if world_position is not None:  # the rotation composed as above, the position in the world
            pose = torch.cat([world_position, pose[..., 3:]], -1)
        return pose

    def frame_encoder(self, key: str):
        """The module with `encode_frames` for one image stream (wrist or a GelSight)."""
        if key == CAMERA:
            return self.vision
        return self.tactile_left if key == GEL_LEFT else self.tactile_right

    def frozen_modules(self) -> list[nn.Module]:
        """The per-frame encoders `freeze_encoders` freezes (the tactile projections still train)."""
        modules = [self.vision]
        if self.fusion is not None:
            modules += [self.tactile_left.frames, self.tactile_right.frames]
        return modules

    def train(self, mode: bool = True):
        super().train(mode)
        if self.config.freeze_encoders:  # frozen encoders compute what their cached features hold
            for module in self.frozen_modules():
                module.eval()
        return self

    def encode_frames(
        self, key: str, images: torch.Tensor, obs: dict | None = None
    ) -> torch.Tensor:
        """(B, T, 3, H, W) -> (B, T, frame_dim) per-frame features of one image stream; taken from
        `obs[key + FEATURES]` where the training loop cached them (frozen encoders)."""
        if obs is not None and key + FEATURES in obs:
            return obs[key + FEATURES]
        encoder = self.frame_encoder(key)
        images = images.to(next(encoder.parameters()).dtype)  # bf16 after optimize_for_inference
        if self.frame_cache is not None and not self.training:
            return self.frame_cache.encode(key, images, encoder.encode_frames)
        b = images.shape[0]
        feats = encoder.encode_frames(rearrange(images, "b t c h w -> (b t) c h w"))
        return rearrange(feats, "(b t) d -> b t d", b=b)

    def encode_observation(self, obs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """-> (global condition (B, cond_dim), the `ActionReference`, weights (B, 3) or None)."""
        visual = rearrange(
            self.encode_frames(CAMERA, obs.get(CAMERA), obs), "b t d -> b (t d)"
        )  # F_v
        weights = None
        parts = [visual]
        if self.fusion is not None:
            tactile = [
                encoder.project_frames(
                    self._tactile_noise(self.encode_frames(key, obs.get(key), obs))
                )
                for key, encoder in ((GEL_LEFT, self.tactile_left), (GEL_RIGHT, self.tactile_right))
            ]
            # After optimize_for_inference the encoders and the fusion may differ in precision.
            params = list(self.fusion.parameters())
            dtype = params[0].dtype if params else visual.dtype
            tactile = [f.to(dtype) for f in tactile]
            fused, weights = self.fusion(visual.to(dtype), tactile)  # F_fusion
            parts = [fused]
        # Thresholds and poses in fp32 even under bf16 autocast (bf16 keeps ~3 digits: mm errors).
        with full_precision(visual.device):
            if self.config.use_dynamic:
                threshold = self.config.dynamic_threshold
                for key in (GEL_LEFT, GEL_RIGHT):
                    if key + DYNAMIC in obs:  # cached by the training loop
                        parts.append(obs[key + DYNAMIC].float().flatten(1))
                    else:
                        parts.append(dynamic_features(obs[key].float(), threshold).flatten(1))
            if self.config.use_contact:
                parts += [self._tactile_noise(f) for f in self.contact_features(obs)]
            proprio, reference = self._poses(obs)
            if self.config.use_proprio:
                proprio = self._proprio_noise(proprio)
                parts.append(self.normalizer.normalize("proprio", proprio).flatten(1))
        return torch.cat([p.float() for p in parts], dim=-1), reference, weights

    def _tactile_noise(self, features: torch.Tensor) -> torch.Tensor:
        """`features` (B, ...) plus, in training, `tactile_noise` x each component's batch spread
        of Gaussian noise (`PolicyConfig.tactile_noise`); unchanged otherwise."""
        scale = self.config.tactile_noise
        if not self.training or scale == 0.0 or features.shape[0] < 2:
            return features
        dims = tuple(range(features.ndim - 1))  # every axis but the feature's: (B, T, d) -> d
        spread = features.detach().float().std(dim=dims, keepdim=True)
        noise = torch.randn(features.shape, device=features.device) * spread * scale
        return features + noise.to(features.dtype)

    def _proprio_noise(self, proprio: torch.Tensor) -> torch.Tensor:
        """`proprio` (B, T_o, 10) with, in training, one N(0, `proprio_noise`) shift per sample of
        the TCP's world x and y in every observed frame (`PolicyConfig.proprio_noise`)."""
        std = self.config.proprio_noise
        if not self.training or std == 0.0:
            return proprio
        shift = torch.randn(proprio.shape[0], 1, 2, device=proprio.device) * std  # (B, 1, 2)
        return torch.cat([proprio[..., :2] + shift, proprio[..., 2:]], dim=-1)

    def contact_features(self, obs) -> list[torch.Tensor]:
        """F_con of both GelSights, each (B, T_t * 3): cached by the training loop or computed,
        standardised with `policy.contact_standardize`."""
        out = []
        for i, key in enumerate((GEL_LEFT, GEL_RIGHT)):
            if key + CONTACT in obs:
                geometry = obs[key + CONTACT].float()  # (B, T_t, 3)
            else:
                if not bool(self.contact_fitted):
                    raise ConfigError(
                        "policy.use_contact: the no-contact GelSight background is not fitted "
                        "(fit_contact_background before training or inference)"
                    )
                frames = obs[key].float()  # (B, T_t, 3, H, W)
                geometry = contact_geometry(
                    frames, self.contact_background[i], self.config.contact_threshold
                )
            if self.config.contact_standardize:
                geometry = (geometry - self.contact_mean[i]) / self.contact_std[i]
            out.append(geometry.flatten(1))  # (B, T_t * 3)
        return out

    # ------------------------------------------------------------------ training

    @torch.no_grad()
    def fit_contact_background(self, left: torch.Tensor, right: torch.Tensor) -> None:
        """The no-contact gel of each sensor: the per-pixel median of frames (N, 3, H, W) in [0, 1]
        that touch nothing (the training episodes' first frames, the gripper open)."""
        if not self.config.use_contact:
            return
        for i, frames in enumerate((left, right)):
            expected = (3, *self.config.tactile_shape)
            if frames.ndim != 4 or tuple(frames.shape[1:]) != expected or len(frames) == 0:
                raise ConfigError(
                    f"fit_contact_background: frames of shape {tuple(frames.shape)}, expected "
                    f"(N >= 1, {', '.join(map(str, expected))})"
                )
            self.contact_background[i] = frames.float().median(dim=0).values
        self.contact_fitted.fill_(1.0)

    @torch.no_grad()
    def fit_contact_statistics(self, left: torch.Tensor, right: torch.Tensor) -> None:
        """`policy.contact_standardize`: each pad's F_con mean and spread over training frames
        (N, 3, H, W) in [0, 1], against the fitted no-contact gel (a spread under `MIN_CONTACT_STD`
        is taken as that: a component that never moves is centred, not blown up)."""
        if not (self.config.use_contact and self.config.contact_standardize):
            return
        if not bool(self.contact_fitted):
            raise ConfigError("fit_contact_statistics: fit the no-contact background first")
        for i, frames in enumerate((left, right)):
            geometry = contact_geometry(
                frames.float(), self.contact_background[i], self.config.contact_threshold
            )  # (N, 3)
            self.contact_mean[i] = geometry.mean(0)
            self.contact_std[i] = geometry.std(0).clamp_min(MIN_CONTACT_STD)

    @torch.no_grad()
    def fit_normalizer(self, lowdim_batch: dict) -> None:
        """Fit the ranges on {'obs': {pos, rot, gripper: (N, T_o, d)}, 'action': (N, H, 10)}."""
        obs = {k: torch.as_tensor(v).float() for k, v in lowdim_batch["obs"].items()}
        action = torch.as_tensor(lowdim_batch[ACTION]).float()
        proprio, reference = self._poses(obs)
        self.normalizer.fit("proprio", proprio, identity=ROT6D)
        # A constant action dimension (the wiping eraser's grip) stays within 0.1 mm of its value.
        self.normalizer.fit(
            ACTION,
            self._actions_to_model(action, reference),
            identity=ROT6D,
            constant_span=CONSTANT_ACTION_SPAN,
        )
        self.normalizer.mark_fitted()

    def compute_loss(self, batch: dict) -> tuple[torch.Tensor, dict]:
        """Diffusion loss: MSE between the UNet's prediction and the noise (or clean sample)."""
        self.normalizer.check_fitted()
        obs = batch["obs"]
        cond, reference, weights = self.encode_observation(obs)
        with full_precision(cond.device):
            action = self._actions_to_model(batch[ACTION].float(), reference)
            target = self.normalizer.normalize(ACTION, action)
        noise = torch.randn_like(target)
        steps = self.config.diffusion.num_train_timesteps
        t = torch.randint(0, steps, (target.shape[0],), device=target.device)
        noisy = self.scheduler.add_noise(target, noise, t)
        pred = self.unet(noisy, t, cond)
        goal = noise if self.config.diffusion.prediction_type == "epsilon" else target
        loss = F.mse_loss(pred.float(), goal)
        info = {"loss": loss.detach()}
        if weights is not None:
            info["attention_weights"] = weights.detach().mean(0)  # [W_V, W_T^l, W_T^r]
        return loss, info

    def parameter_groups(self, lr: float, vision_lr: float, weight_decay: float) -> list[dict]:
        """AdamW groups: pretrained ViT encoders at `vision_lr`, everything else at `lr`."""
        pretrained = []
        if self.config.vision.pretrained:
            pretrained.append(self.vision)
        tactile_vit = self.fusion is not None and self.config.tactile.backbone == "vit"
        if tactile_vit and self.config.tactile.vit.pretrained:
            pretrained += [self.tactile_left.frames, self.tactile_right.frames]
        slow = {id(p) for m in pretrained for p in m.parameters()}
        groups = [
            {"name": "pretrained_encoders", "params": [], "lr": vision_lr},
            {"name": "policy", "params": [], "lr": lr},
        ]
        for p in self.parameters():
            if p.requires_grad:
                groups[0 if id(p) in slow else 1]["params"].append(p)
        for g in groups:
            g["weight_decay"] = weight_decay
        return [g for g in groups if g["params"]]

    # ------------------------------------------------------------------ inference

    def reset(self) -> None:
        """Forget per-episode state (frame-feature cache, last attention weights)."""
        self.last_attention_weights = None
        if self.frame_cache is not None:
            self.frame_cache.clear()

    def optimize_for_inference(
        self, precision: str = "auto", cache_frames: bool = True, compile: bool = False
    ) -> GelFusionPolicy:
        """In place: frame-feature cache, bf16/fp16 weights, optional compiled UNet (see fast.py)."""
        from gelfusion.models.fast import optimize_for_inference

        return optimize_for_inference(self, precision, cache_frames, compile)

    def make_generator(self, seed: int | None, device: torch.device) -> torch.Generator | None:
        if seed is None:
            return None
        return torch.Generator(device=device).manual_seed(seed)

    def denoise(self, cond: torch.Tensor, generator=None, num_inference_steps=None):
        """Run the reverse diffusion from Gaussian noise: (B, cond_dim) -> (B, H, 10) normalised."""
        c = self.config
        shape = (cond.shape[0], c.action_horizon, ACTION_DIM)
        sample = torch.randn(shape, generator=generator, device=cond.device, dtype=torch.float32)
        if c.diffusion.scheduler == "ddim":
            self.scheduler.set_timesteps(num_inference_steps or c.diffusion.num_inference_steps)
        else:
            self.scheduler.set_timesteps(c.diffusion.num_train_timesteps)
        dtype = next(self.unet.parameters()).dtype
        cond = cond.to(dtype)
        if self.film_cache is not None:  # optimised: FiLM condition part computed once per call
            parts = self.film_cache.condition_parts(cond)
        for t in self.scheduler.timesteps:
            if self.film_cache is not None:
                eps = self.unet_forward(sample.to(dtype), self.film_cache.films(t, parts))
            else:
                eps = self.unet(sample.to(dtype), t.to(cond.device), cond)
            sample = self.scheduler.step(eps.float(), t, sample, generator=generator).prev_sample
        return sample

    @torch.no_grad()
    def predict_action(
        self,
        obs: dict[str, torch.Tensor],
        generator: torch.Generator | None = None,
        seed: int | None = None,
        num_inference_steps: int | None = None,
    ) -> torch.Tensor:
        """Batched observations (B, T, ...) -> (B, 16, 10) absolute actions in real units.

        The same `seed` (or an equally seeded `generator`) gives the same actions.
        """
        return self.sample_actions(obs, 1, generator, seed, num_inference_steps)[:, 0]

    @torch.no_grad()
    def sample_actions(
        self,
        obs: dict[str, torch.Tensor],
        num_samples: int,
        generator: torch.Generator | None = None,
        seed: int | None = None,
        num_inference_steps: int | None = None,
    ) -> torch.Tensor:
        """(B, T, ...) -> (B, K, 16, 10): K chunks for each observation, encoded once, denoised
        from K draws of the noise in one batch. K = 1 is `predict_action`'s draw."""
        if num_samples < 1:
            raise ConfigError(f"num_samples={num_samples}: expected >= 1")
        self.normalizer.check_fitted()
        device = next(self.parameters()).device
        keys = self.expected_shapes()
        obs = {k: torch.as_tensor(v).to(device) for k, v in obs.items() if k in keys}
        self.validate_obs(obs)
        if generator is None:
            generator = self.make_generator(seed, device)
        cond, reference, weights = self.encode_observation(obs)
        self.last_attention_weights = weights.float() if weights is not None else None
        B, K = cond.shape[0], num_samples
        if K > 1:  # (B, D) -> (B*K, D), each observation's K rows together
            cond = cond.repeat_interleave(K, 0)
            reference = ActionReference(*(r.repeat_interleave(K, 0) for r in reference))
        action = self.actions_from_condition(cond, reference, generator, num_inference_steps)
        return action.reshape(B, K, *action.shape[1:])  # (B, K, H, 10)

    @torch.no_grad()
    def actions_from_condition(
        self,
        cond: torch.Tensor,
        reference: ActionReference,
        generator=None,
        num_inference_steps=None,
    ) -> torch.Tensor:
        """(B, cond_dim) global condition -> (B, H, 10) absolute actions in real units."""
        sample = self.denoise(cond, generator, num_inference_steps)
        return self._actions_from_model(self.normalizer.unnormalize(ACTION, sample), reference)

    # ------------------------------------------------------------------ checkpoints

    def save_pretrained(self, directory: str | Path, experiment_config=None) -> Path:
        """Write model.safetensors (weights + normaliser) and config.json (resolved config)."""
        from safetensors.torch import save_model

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        save_model(self, str(directory / WEIGHTS_FILE))
        data = to_dict(experiment_config) if experiment_config is not None else {}
        data["policy"] = to_dict(self.config)
        (directory / CONFIG_FILE).write_text(json.dumps(data, indent=2))
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path, device: str = "cpu") -> GelFusionPolicy:
        """Rebuild from `save_pretrained` output (no pretrained-weight download)."""
        from safetensors.torch import load_model

        directory = Path(directory)
        for name in (CONFIG_FILE, WEIGHTS_FILE):
            if not (directory / name).is_file():
                raise CheckpointError(f"{directory}: missing {name}")
        try:
            data = json.loads((directory / CONFIG_FILE).read_text())
        except json.JSONDecodeError as e:
            raise CheckpointError(f"{directory / CONFIG_FILE}: not JSON ({e})") from None
        if "policy" not in data:
            raise CheckpointError(f"{directory / CONFIG_FILE}: has no 'policy' section")
        policy = cls(policy_config_from_dict(data["policy"]), load_pretrained=False)
        try:
            load_model(policy, str(directory / WEIGHTS_FILE), strict=True, device=device)
        except Exception as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise CheckpointError(f"{directory / WEIGHTS_FILE}: {first[:300]}") from None
        return policy.to(device).eval()
