"""Typed experiment configuration: the dataclasses are the schema, validated in `__post_init__`.

A preset is the size's image shapes (`SIZES`), `presets/base_<size>.yaml` (the network sizes) and
`presets/<variant>.yaml` (what the paper's variant changes), merged in that order, then
command-line overrides such as `policy.unet.down_dims=[64,128,256]` or `train.lr=1e-4` (values
parsed as YAML). Every field has a default, so a YAML file only states what differs. Loading and
merging are OmegaConf structured configs (`gelfusion.structured`, which says why OmegaConf): a
wrong name or value is a one-line `ConfigError` naming the field, with the valid fields or the
expected type. To add a field, add it to the dataclass with a default and a comment: loading,
overrides, `to_dict` and `from_dict` pick it up.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf

from gelfusion.errors import ConfigError
from gelfusion.io import write_text_atomic
from gelfusion.schema import CAMERA, GEL_LEFT, GEL_RIGHT
from gelfusion.structured import Source, build, override_sources, read_yaml
from gelfusion.tactile import DEFAULT_DIFF_THRESHOLD, DEFAULT_RESIDUAL_THRESHOLD

PRESET_DIR = Path(__file__).parent / "presets"


@dataclass(frozen=True)
class Size:
    """The image sizes of one network size (its networks are in `presets/base_<name>.yaml`)."""

    camera_shape: tuple[int, int]  # wrist camera (H, W), in the policy and the simulation
    tactile_shape: tuple[int, int]  # each GelSight (H, W)


# The one table of sizes: presets, training, collection, evaluation and the sim rig read it.
SIZES: dict[str, Size] = {
    "small": Size(camera_shape=(96, 96), tactile_shape=(64, 64)),  # CPU: minutes per variant
    "paper": Size(camera_shape=(224, 224), tactile_shape=(224, 224)),  # the paper's (Sec. 3)
}
DEFAULT_SIZE = "small"  # what every command uses when no size is given


def wrist_render_size(size: str, camera_shape) -> tuple[int, int] | None:
    """The wrist camera's render size for a network that reads `camera_shape` (H, W) at `size`:
    that shape where it holds more pixels than the size renders (frames are rendered, never
    upsampled), else None (the size's own, resized down as its stores are)."""
    h, w = (int(v) for v in camera_shape)
    default = SIZES[size].camera_shape
    return (h, w) if h * w > default[0] * default[1] else None


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


def _one_of(name: str, value: Any, allowed: tuple) -> None:
    _check(value in allowed, f"{name}={value!r} must be one of {', '.join(map(repr, allowed))}")


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def _positive(name: str, value: Any) -> None:
    _check(_finite(value) and value > 0, f"{name}={value!r} must be a finite number > 0")


MAX_LR = 1.0  # AdamW learning rates above this are a typo, not a schedule (the paper uses 3e-4)


# ----------------------------------------------------------------------------- policy sections


@dataclass
class VitConfig:
    """A per-frame image encoder: a timm ViT whose CLS token is the frame's feature (the paper's
    CLIP), or Diffusion Policy's from-scratch ResNet-18 with GroupNorm and spatial softmax."""

    backbone: str = "vit"  # 'vit' (CLS token) | 'resnet18_spatial' (DP / robomimic keypoints)
    model_name: str = "vit_base_patch16_clip_224.openai"  # timm name (architecture + weights tag)
    pretrained: bool = True  # load pretrained weights (from `weights`, else by timm name: internet)
    weights: str = ""  # local .safetensors/.pth state dict; empty = download by timm name
    patch_size: int | None = None  # None = the timm model's own (16); smaller sizes override
    embed_dim: int | None = None  # None = the timm model's own (768)
    depth: int | None = None  # None = the timm model's own (12 blocks)
    num_heads: int | None = None  # None = the timm model's own (12)
    resnet_width: int = 64  # resnet18_spatial: channels of the first stage (64 = ResNet-18)
    keypoints: int = 32  # resnet18_spatial: spatial-softmax keypoints (x, y each), as DP
    output_stride: int = 32  # resnet18_spatial: 16 dilates the last stage (a 6x6 map at 96 px)

    def __post_init__(self):
        _one_of("backbone", self.backbone, ("vit", "resnet18_spatial"))
        _one_of("output_stride", self.output_stride, (8, 16, 32))
        _positive("resnet_width", self.resnet_width)
        _positive("keypoints", self.keypoints)
        for name in ("patch_size", "embed_dim", "depth", "num_heads"):
            value = getattr(self, name)
            _check(value is None or value > 0, f"{name}={value!r} must be > 0 or null")
        if self.embed_dim is not None and self.num_heads is not None:
            _check(
                self.embed_dim % self.num_heads == 0,
                f"embed_dim={self.embed_dim} must be divisible by num_heads={self.num_heads}",
            )

    def timm_overrides(self) -> dict[str, int]:
        """The architecture kwargs passed to `timm.create_model` (only the ones set)."""
        names = ("patch_size", "embed_dim", "depth", "num_heads")
        return {n: getattr(self, n) for n in names if getattr(self, n) is not None}


@dataclass
class TactileEncoderConfig:
    """Geometric channel: a per-frame encoder for each GelSight (left and right are separate)."""

    backbone: str = "resnet18"  # 'resnet18' | 'resnet34' (from scratch, GroupNorm) | 'vit' (CLS)
    resnet_width: int = 64  # channels of the first ResNet stage (64 = torchvision's ResNet)
    pool_head_dim: int = 64  # AttentionPool2d head size (CLIP uses 64)
    vit: VitConfig = field(default_factory=lambda: VitConfig(pretrained=True))  # backbone 'vit'

    def __post_init__(self):
        _one_of("backbone", self.backbone, ("resnet18", "resnet34", "vit"))
        _positive("resnet_width", self.resnet_width)
        _check(
            (8 * self.resnet_width) % self.pool_head_dim == 0,
            f"pool_head_dim={self.pool_head_dim} must divide the final width 8*resnet_width="
            f"{8 * self.resnet_width}",
        )


@dataclass
class FusionConfig:
    """How the visual and tactile features are combined (Sec. 3 and the paper's baselines)."""

    type: str = "cross_attention"  # 'cross_attention' | 'concat' | 'self_attention' | 'none'
    num_heads: int = 8  # heads of the self-attention baseline's TransformerEncoderLayer
    dropout: float = 0.0  # attention dropout (the paper states none)

    def __post_init__(self):
        _one_of("type", self.type, ("cross_attention", "concat", "self_attention", "none"))
        _positive("num_heads", self.num_heads)
        _check(0.0 <= self.dropout < 1.0, f"dropout={self.dropout!r} must be in [0, 1)")


@dataclass
class UnetConfig:
    """ConditionalUnet1D of Diffusion Policy (FiLM scale and bias from the global condition)."""

    down_dims: tuple[int, ...] = (256, 512, 1024)  # channels per level; len-1 downsamplings
    kernel_size: int = 5  # temporal convolution kernel
    n_groups: int = 8  # GroupNorm groups in every conv block
    step_embed_dim: int = 128  # sinusoidal diffusion-step embedding size

    def __post_init__(self):
        self.down_dims = tuple(self.down_dims)
        _check(len(self.down_dims) >= 1, f"down_dims={list(self.down_dims)} must not be empty")
        for d in self.down_dims:
            _check(
                d > 0 and d % self.n_groups == 0,
                f"down_dims={list(self.down_dims)}: each must be a positive multiple of "
                f"n_groups={self.n_groups}",
            )
        _check(self.kernel_size % 2 == 1, f"kernel_size={self.kernel_size} must be odd")
        _check(self.step_embed_dim % 2 == 0, f"step_embed_dim={self.step_embed_dim} must be even")


@dataclass
class DiffusionConfig:
    """The noise scheduler (diffusers), as UMI configures it."""

    scheduler: str = "ddim"  # 'ddim' | 'ddpm'
    num_train_timesteps: int = 50  # diffusion steps during training
    num_inference_steps: int = 16  # denoising steps in predict_action (DDIM; DDPM uses all)
    beta_schedule: str = "squaredcos_cap_v2"  # diffusers beta schedule name
    clip_sample: bool = True  # clip the predicted clean sample to [-1, 1]
    prediction_type: str = "epsilon"  # 'epsilon' (the paper/UMI) | 'sample'

    def __post_init__(self):
        _one_of("scheduler", self.scheduler, ("ddim", "ddpm"))
        _one_of("beta_schedule", self.beta_schedule, ("squaredcos_cap_v2", "linear"))
        _one_of("prediction_type", self.prediction_type, ("epsilon", "sample"))
        _positive("num_train_timesteps", self.num_train_timesteps)
        _check(
            0 < self.num_inference_steps <= self.num_train_timesteps,
            f"num_inference_steps={self.num_inference_steps} must be in "
            f"[1, num_train_timesteps={self.num_train_timesteps}]",
        )


@dataclass
class PolicyConfig:
    """The GelFusion network: observation shapes, encoders, fusion, condition and diffusion head."""

    camera_shape: tuple[int, int] = (224, 224)  # wrist image (H, W) fed to the policy
    tactile_shape: tuple[int, int] = (224, 224)  # GelSight image (H, W), both sensors
    n_obs_steps: int = 2  # T_o: wrist and proprioception frames per observation
    tactile_obs_steps: int = 2  # T_t: GelSight frames (3 or 4 in the long-horizon variants)
    action_horizon: int = 16  # actions predicted per call
    action_mode: str = "relative"  # 'relative' to the last observed pose (UMI) | 'absolute'
    # The poses of the condition: None = action_mode's; 'absolute' keeps the world pose (the
    # height above the table) in view of relative actions (UMI's obs_pose_repr / action_pose_repr)
    proprio_mode: str | None = None
    # False drops proprioception (poses and gripper width) from the condition (beyond the paper,
    # a diagnostic): relative actions still start from the last observed pose, but the head no
    # longer sees how the arm moved. It tells whether a policy finds contact in its own kinematics.
    use_proprio: bool = True
    # 'absolute' gripper width (Diffusion Policy, UMI) | 'relative' to the last measured width:
    # then a grasp's squeeze (command minus measured width) is the predicted quantity itself
    gripper_mode: str = "absolute"
    # m; 0 = linear. With gripper_mode=relative, the squeeze g is modelled as symlog
    # s * sign(g) * log(1 + |g| / s) (DreamerV3's companding), so the normaliser's [-1, 1] spends
    # its resolution on the millimetre squeezes of a grasp, not on the centimetres of an opening.
    gripper_symlog: float = 0.0
    # m; 0 = linear. With action_mode=relative, each translation component d of the chunk is
    # modelled as s * sign(d) * log(1 + |d| / s): a chunk that holds still or corrects by a
    # millimetre keeps as much of the normaliser's [-1, 1] as one that crosses the workspace.
    position_symlog: float = 0.0
    # 'relative' = action_mode's; 'absolute' (with action_mode=relative): the chunk's height is the
    # TCP's world z and its horizontal translation the world-frame displacement from the last
    # observed TCP (companded by position_symlog), so a carry keeps the height the task fixes in
    # the world while the approach stays relative to where the wrist camera looks from.
    action_height: str = "relative"
    # 'relative' = action_mode's; 'absolute' (with action_mode=relative): the chunk's rotation is
    # the TCP's world orientation, not a turn from the last observed one. With relative
    # proprioception a head cannot see how far a contact has tipped the gripper, so a relative
    # turn back is not learnable, and an orientation a task holds fixed in the world is.
    action_rotation: str = "relative"
    obs_stride: int = 1  # frames between observation steps (the dataset samples with it)
    vision: VitConfig = field(default_factory=VitConfig)  # wrist encoder (CLS per frame)
    tactile: TactileEncoderConfig = field(default_factory=TactileEncoderConfig)  # geometric channel
    fusion: FusionConfig = field(default_factory=FusionConfig)  # 'none' = vision only
    use_dynamic: bool = True  # append the dynamic channel F_dyn to the condition
    dynamic_threshold: float = DEFAULT_DIFF_THRESHOLD  # binarization threshold in [0, 1] grey units
    # Append the contact channel F_con (beyond the paper): per GelSight frame, the area and centroid
    # of its difference from the no-contact gel (`gelfusion.tactile.contact_geometry`), against a
    # background fitted on the training episodes' first frames and saved with the policy.
    use_contact: bool = False
    contact_threshold: float = DEFAULT_RESIDUAL_THRESHOLD  # residual threshold in [0, 1] units
    # F_con standardised per pad and component by its mean and spread over the training frames
    # (fitted with the no-contact gel, saved with the policy). Raw, the centroid along the pads
    # moves by 0.08 per millimetre of a carried peg's in-hand offset (insertion). Measured there
    # (results/insertion/investigation.md, section 29): no change in how much of the offset the
    # head reads, nor in the closed loop, so off by default.
    contact_standardize: bool = False
    # Training only: Gaussian noise added to every GelSight frame feature and F_con value, in units
    # of that component's spread over the batch, so the head reads touch's coarse state (contact,
    # where it sits) and cannot key on an imprint's fine detail; 0 = none.
    tactile_noise: float = 0.0
    # m; training only: one Gaussian draw of this std per sample shifts the horizontal TCP position
    # of every observed frame in the condition (the action targets keep the true pose), so the head
    # cannot copy its own pose into a target and reads the target from the images (or any feature
    # that tells it) instead; the height and the motion between the frames are kept. 0 = none.
    proprio_noise: float = 0.0
    unet: UnetConfig = field(default_factory=UnetConfig)  # diffusion head
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)  # noise scheduler
    encoders: str = ""  # `gelfusion pretrain` file loaded into the wrist and GelSight encoders
    freeze_encoders: bool = False  # train only fusion + UNet, on per-frame features cached once

    def __post_init__(self):
        _check(
            not self.freeze_encoders or bool(self.encoders),
            "freeze_encoders=true needs policy.encoders=<a `gelfusion pretrain` file> "
            "(frozen random encoders learn nothing)",
        )
        self.camera_shape = tuple(self.camera_shape)
        self.tactile_shape = tuple(self.tactile_shape)
        for name in ("camera_shape", "tactile_shape"):
            shape = getattr(self, name)
            _check(
                len(shape) == 2 and all(isinstance(s, int) and s >= 32 for s in shape),
                f"{name}={list(shape)} must be [H, W] with H, W >= 32",
            )
        for name in ("n_obs_steps", "tactile_obs_steps", "action_horizon", "obs_stride"):
            _positive(name, getattr(self, name))
        _one_of("action_mode", self.action_mode, ("relative", "absolute"))
        if self.proprio_mode is not None:
            _one_of("proprio_mode", self.proprio_mode, ("relative", "absolute"))
        _one_of("gripper_mode", self.gripper_mode, ("absolute", "relative"))
        _check(
            self.gripper_symlog >= 0.0,
            f"gripper_symlog={self.gripper_symlog!r} must be >= 0 metres (0 = linear)",
        )
        _check(
            self.gripper_symlog == 0.0 or self.gripper_mode == "relative",
            f"gripper_symlog={self.gripper_symlog!r} needs gripper_mode=relative (an absolute "
            "width has no zero to compand around)",
        )
        _check(
            _finite(self.position_symlog) and self.position_symlog >= 0.0,
            f"position_symlog={self.position_symlog!r} must be >= 0 metres (0 = linear)",
        )
        _check(
            self.position_symlog == 0.0 or self.action_mode == "relative",
            f"position_symlog={self.position_symlog!r} needs action_mode=relative (an absolute "
            "position has no zero to compand around)",
        )
        _one_of("action_height", self.action_height, ("relative", "absolute"))
        _check(
            self.action_height == "relative" or self.action_mode == "relative",
            f"action_height={self.action_height!r} needs action_mode=relative (absolute actions "
            "hold the world height already)",
        )
        _one_of("action_rotation", self.action_rotation, ("relative", "absolute"))
        _check(
            self.action_rotation == "relative" or self.action_mode == "relative",
            f"action_rotation={self.action_rotation!r} needs action_mode=relative (absolute "
            "actions hold the world orientation already)",
        )
        _check(
            not self.use_dynamic or self.tactile_obs_steps >= 2,
            f"use_dynamic needs tactile_obs_steps >= 2 (got {self.tactile_obs_steps})",
        )
        _check(
            0.0 < self.dynamic_threshold < 1.0,
            f"dynamic_threshold={self.dynamic_threshold!r} must be in (0, 1) grey units",
        )
        _check(
            0.0 < self.contact_threshold < 1.0,
            f"contact_threshold={self.contact_threshold!r} must be in (0, 1) intensity units",
        )
        _check(
            self.use_contact or not self.contact_standardize,
            "contact_standardize=true standardises the contact channel: it needs use_contact=true",
        )
        _check(
            _finite(self.tactile_noise) and self.tactile_noise >= 0.0,
            f"tactile_noise={self.tactile_noise!r} must be >= 0 (a share of each feature's spread)",
        )
        _check(
            _finite(self.proprio_noise) and self.proprio_noise >= 0.0,
            f"proprio_noise={self.proprio_noise!r} must be >= 0 metres (0 = none)",
        )
        _check(
            self.proprio_noise == 0.0
            or (self.use_proprio and (self.proprio_mode or self.action_mode) == "absolute"),
            f"proprio_noise={self.proprio_noise!r} needs use_proprio=true and absolute poses in "
            "the condition (action_mode=absolute or proprio_mode=absolute): poses relative to the "
            "last one do not change under a shift",
        )
        downsamplings = len(self.unet.down_dims) - 1
        _check(
            self.action_horizon % (2**downsamplings) == 0,
            f"action_horizon={self.action_horizon} must be divisible by 2**{downsamplings} "
            f"(unet.down_dims has {len(self.unet.down_dims)} levels)",
        )

    @property
    def uses_tactile_images(self) -> bool:
        """Whether the policy reads the GelSight images (geometric or dynamic channel)."""
        return self.fusion.type != "none" or self.use_dynamic or self.use_contact

    @property
    def image_shapes(self) -> dict[str, tuple[int, int]]:
        """(H, W) per image key the policy reads: what the dataset must resize to."""
        shapes = {CAMERA: self.camera_shape}
        if self.uses_tactile_images:
            shapes[GEL_LEFT] = self.tactile_shape
            shapes[GEL_RIGHT] = self.tactile_shape
        return shapes


# ----------------------------------------------------------------------------- data and training


@dataclass
class DataConfig:
    """Where the demonstrations are and how they are windowed and augmented."""

    store: str = ""  # path of the episode store (zarr); empty = given on the command line
    val_ratio: float = 0.05  # fraction of episodes held out for validation
    seed: int = 42  # seed of the train/validation split
    num_workers: int = 0  # DataLoader worker processes
    augment: bool = True  # random crop + colour jitter on the wrist camera (training only)
    crop_ratio: float = 0.95  # random-crop side as a fraction of the image (training only)
    color_jitter: bool = True  # brightness/contrast/saturation/hue jitter (training only)
    cache_images: bool = (
        True  # keep decoded, resized frames in memory (up to 8 GB; else per sample)
    )
    # policy.freeze_encoders: views of every frame in the feature cache. 1 = the evaluation view
    # only (no augmentation reaches the head); V > 1 adds V - 1 augmented views, one drawn per
    # image key and training window (gelfusion.training.features).
    feature_views: int = 1
    # Intervention-weighted regression (Mandlekar et al., 2020): the share of each epoch's
    # training windows drawn from take-over episodes (`gelfusion dagger`, meta source
    # "dagger:..."), the rest from the demonstrations; 0 = every window equally often.
    take_over_share: float = 0.0
    # the gates whose take-overs that share is drawn from, comma-separated as `gelfusion dagger
    # --gates` names them (e.g. "rim,hole"; the others count as demonstrations); empty = every gate
    take_over_gates: str = ""

    def __post_init__(self):
        _check(
            0.0 <= self.take_over_share < 1.0,
            f"take_over_share={self.take_over_share!r} must be in [0, 1)",
        )
        _check(
            not self.take_over_gates or self.take_over_share > 0,
            f"take_over_gates={self.take_over_gates!r} names the take-overs that take_over_share "
            "draws from: set take_over_share > 0",
        )
        _check(0.0 <= self.val_ratio < 1.0, f"val_ratio={self.val_ratio!r} must be in [0, 1)")
        _check(0.5 <= self.crop_ratio <= 1.0, f"crop_ratio={self.crop_ratio!r} must be in [0.5, 1]")
        _check(self.num_workers >= 0, f"num_workers={self.num_workers!r} must be >= 0")
        _check(0 <= self.seed < 2**32, f"seed={self.seed!r} must be in [0, 2**32)")
        _check(self.feature_views >= 1, f"feature_views={self.feature_views!r} must be >= 1")
        _check(
            self.feature_views == 1 or self.augment,
            f"feature_views={self.feature_views!r} augments the feature cache: needs augment=true",
        )


@dataclass
class TrainConfig:
    """Optimisation as the paper states it (AdamW, cosine LR, EMA, bf16)."""

    lr: float = 3e-4  # AdamW learning rate
    vision_lr: float = 3e-5  # learning rate of pretrained encoders (fine-tuning)
    betas: tuple[float, float] = (0.95, 0.999)  # AdamW betas
    eps: float = 1e-8  # AdamW epsilon
    weight_decay: float = 1e-6  # AdamW weight decay
    batch_size: int = 64  # samples per optimiser step (over all devices)
    epochs: int = 50  # passes over the training set
    max_steps: int | None = None  # stop after this many steps (overrides epochs when set)
    warmup_steps: int = 500  # linear warm-up before the cosine schedule
    lr_schedule: str = "cosine"  # 'cosine' | 'constant'
    grad_clip: float | None = None  # max gradient norm; null = no clipping
    ema: bool = True  # keep an EMA of the weights for evaluation
    ema_power: float = 0.75  # EMA warm-up power (Diffusion Policy's EMAModel)
    ema_max_decay: float = 0.9999  # EMA decay ceiling
    mixed_precision: str = "auto"  # 'auto' (bf16 where supported) | 'bf16' | 'no'
    seed: int = 0  # seed of initialisation, sampling and augmentation
    checkpoint_every: int = 10  # epochs between checkpoints
    val_every: int = 1  # epochs between validation passes
    log_backend: str = "tensorboard"  # 'tensorboard' | 'wandb'
    checkpoint_every_steps: int = 0  # also save `latest` every this many steps (0: epoch ends only)
    log_every_steps: int = 10  # steps between logged training losses
    # torch threads for the optimizer steps on a CPU, and for the trained policy's rollouts in
    # `gelfusion eval`, where the `gelfusion` command picked the count (a user's OMP_NUM_THREADS
    # wins); null: one per usable core. Frozen encoders are cached first, at every core.
    cpu_threads: int | None = None

    def __post_init__(self):
        self.betas = tuple(self.betas)
        for name in ("lr", "vision_lr"):  # AdamW diverges to NaN far below 1 already
            value = getattr(self, name)
            _check(
                _finite(value) and 0 < value <= MAX_LR,
                f"{name}={value!r} must be a finite number in (0, {MAX_LR}]",
            )
        _check(_finite(self.eps) and 0 < self.eps < 1, f"eps={self.eps!r} must be in (0, 1)")
        for name in ("batch_size", "epochs"):
            _positive(name, getattr(self, name))
        _check(
            len(self.betas) == 2 and all(0.0 <= b < 1.0 for b in self.betas),
            f"betas={list(self.betas)} must be two numbers in [0, 1)",
        )
        _check(
            _finite(self.weight_decay) and self.weight_decay >= 0,
            f"weight_decay={self.weight_decay!r} must be a finite number >= 0",
        )
        _check(
            self.max_steps is None or self.max_steps > 0,
            f"max_steps={self.max_steps!r} must be > 0 or null",
        )
        _check(self.warmup_steps >= 0, f"warmup_steps={self.warmup_steps!r} must be >= 0")
        _one_of("lr_schedule", self.lr_schedule, ("cosine", "constant"))
        _check(
            self.grad_clip is None or (_finite(self.grad_clip) and self.grad_clip > 0),
            f"grad_clip={self.grad_clip!r} must be a finite number > 0 or null",
        )
        _check(0.0 < self.ema_max_decay < 1.0, f"ema_max_decay={self.ema_max_decay!r} not in (0,1)")
        _check(
            _finite(self.ema_power) and self.ema_power > 0,
            f"ema_power={self.ema_power!r} must be a finite number > 0",
        )
        _one_of("mixed_precision", self.mixed_precision, ("auto", "bf16", "no"))
        _check(0 <= self.seed < 2**32, f"seed={self.seed!r} must be in [0, 2**32)")
        _one_of("log_backend", self.log_backend, ("tensorboard", "wandb"))
        _positive("checkpoint_every", self.checkpoint_every)
        _positive("val_every", self.val_every)
        _check(
            self.checkpoint_every_steps >= 0,
            f"checkpoint_every_steps={self.checkpoint_every_steps!r} must be >= 0",
        )
        _positive("log_every_steps", self.log_every_steps)
        _check(
            self.cpu_threads is None
            or (isinstance(self.cpu_threads, int) and self.cpu_threads > 0),
            f"cpu_threads={self.cpu_threads!r} must be an integer > 0 or null",
        )


@dataclass
class ExperimentConfig:
    """Everything one run needs: which preset it came from, the policy, the data and training."""

    preset: str = "gelfusion"  # the variant name (informational once resolved)
    task: str = ""  # the task whose recipe (presets/tasks/) was merged; "" for none
    size: str = DEFAULT_SIZE  # a key of SIZES: the row the image shapes came from
    description: str = ""  # one line from the preset file
    policy: PolicyConfig = field(default_factory=PolicyConfig)  # the network
    data: DataConfig = field(default_factory=DataConfig)  # the demonstrations
    train: TrainConfig = field(default_factory=TrainConfig)  # the optimisation

    def __post_init__(self):
        _one_of("size", self.size, SIZES)


# ----------------------------------------------------------------------------- loading


def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict (lists for tuples, as a saved config reads back) ready for YAML/JSON."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def from_dict(values: dict[str, Any]) -> ExperimentConfig:
    """Build and validate an `ExperimentConfig` from a (possibly partial) nested dict."""
    return build(ExperimentConfig, Source("", values))


def policy_config_from_dict(values: dict[str, Any]) -> PolicyConfig:
    """Build and validate a `PolicyConfig` (used when loading a checkpoint)."""
    return build(PolicyConfig, Source("policy", values), path="policy")


# ----------------------------------------------------------------------------- presets


def available_presets() -> list[str]:
    """Variant names: every `presets/<name>.yaml` that is not a size base."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml") if not p.stem.startswith("base_"))


# What a recipe's `pretrain:` may set, and the check of each value (`gelfusion pretrain`'s).
PRETRAIN_RECIPE_FIELDS = {
    "episodes": ("a positive integer", lambda v: _is_int(v) and v >= 1),
    "epochs": ("a positive integer", lambda v: _is_int(v) and v >= 1),
    "noise": ("a std in [0, 0.05] m", lambda v: _is_real(v) and 0 <= v <= 0.05),
    "noise_phases": ("all or free_space", lambda v: v in ("all", "free_space")),
    "balance_phases": ("true or false", lambda v: isinstance(v, bool)),
}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def task_recipe(task: str, size: str) -> tuple[Path | None, dict[str, Any]]:
    """`presets/tasks/<task>_<size>.yaml`: what one task needs at one size on top of the size's
    base (an action representation, a longer schedule), with the measurement that chose it.
    -> (its path, its contents); (None, {}) where the task needs nothing beyond the base. Its
    `pretrain:` section holds `gelfusion pretrain` defaults (PRETRAIN_RECIPE_FIELDS)."""
    from gelfusion.sim.contract import TASKS  # the registry only: imports no simulator

    _one_of("task", task, tuple(TASKS))
    _one_of("size", size, tuple(SIZES))
    path = PRESET_DIR / "tasks" / f"{task}_{size}.yaml"
    if not path.is_file():
        return None, {}
    recipe = OmegaConf.to_container(read_yaml(path, "task recipe"))
    pretrain = recipe.get("pretrain", {})
    _check(
        isinstance(pretrain, dict) and set(pretrain) <= set(PRETRAIN_RECIPE_FIELDS),
        f"{path}: pretrain must be a mapping of {', '.join(PRETRAIN_RECIPE_FIELDS)}",
    )
    for key, value in pretrain.items():
        expected, ok = PRETRAIN_RECIPE_FIELDS[key]
        _check(ok(value), f"{path}: pretrain.{key}={value!r} must be {expected}")
    return path, recipe


def recipe_pretrain(task: str, size: str) -> dict[str, Any]:
    """The task recipe's `gelfusion pretrain` defaults ({} for none)."""
    return dict(task_recipe(task, size)[1].get("pretrain", {}))


def load_preset(
    name: str = "gelfusion",
    size: str = DEFAULT_SIZE,
    overrides: list[str] | None = None,
    task: str | None = None,
) -> ExperimentConfig:
    """Resolve SIZES[size] + `base_<size>.yaml` + the task's recipe (`task_recipe`, when `task`
    is given and has one) + `<name>.yaml` + overrides into a config."""
    presets = available_presets()
    _check(name in presets, f"unknown preset {name!r}; available: {', '.join(presets)}")
    _one_of("size", size, tuple(SIZES))
    shapes = dataclasses.asdict(SIZES[size])
    base, variant = PRESET_DIR / f"base_{size}.yaml", PRESET_DIR / f"{name}.yaml"
    path, recipe = task_recipe(task, size) if task else (None, {})
    recipe = {k: v for k, v in recipe.items() if k != "pretrain"}
    return build(
        ExperimentConfig,
        Source(f"size {size!r}", {"policy": shapes}),
        Source(str(base), read_yaml(base, "preset")),
        *([Source(str(path), recipe)] if path else []),
        Source(str(variant), read_yaml(variant, "preset")),
        Source("", {"preset": name, "size": size, "task": task or ""}),
        *override_sources(overrides),
    )


def save_config(config: ExperimentConfig, path: str | Path) -> None:
    """Write the resolved config as YAML (.yaml/.yml) or JSON (anything else), atomically."""
    path = Path(path)
    data = to_dict(config)
    if path.suffix in (".yaml", ".yml"):
        write_text_atomic(path, yaml.safe_dump(data, sort_keys=False))
    else:
        write_text_atomic(path, json.dumps(data, indent=2))


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read a config saved by `save_config` (YAML or JSON), with overrides merged over it."""
    return build(ExperimentConfig, Source(str(path), read_yaml(path)), *override_sources(overrides))
