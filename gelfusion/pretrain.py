"""In-domain encoder pretraining on privileged simulation labels (`gelfusion pretrain`).

A CPU-sized policy trained from random init does not learn to localise. Instead of a web-scale
CLIP, the policy's own wrist encoder and GelSight trunk are pretrained once per task on simulated
frames whose labels come from the simulator (`<task>/labels.py`: object positions in the TCP
frame, contact forces, penetration statistics), then every variant and seed loads the file
(`policy.encoders=`, `gelfusion.models.encoder_file`).

Data: the task's scripted expert on `train_scenarios(n, PRETRAIN_SEED + seed)` (never the test
scenarios, never the default demonstrations' seed), with DART-style Gaussian noise on the executed
TCP position and gripper width (the expert keeps its own plan), so frames cover the neighbourhood
of the demonstrations a learned policy visits; failed episodes are kept (their labels are valid).
On insertion, `grasp_miss` / `grasp_offset` have the expert land beside the peg or close off its
centre (as `gelfusion collect` can), so the frames hold pegs carried off the TCP; `hole_miss` has
its carry end beside the hole, so they hold the peg lowered beside the hole and brought over it.
Training: the vision encoder + an MLP head regresses the standardised vision labels from one wrist
frame; one tactile trunk + head regresses a pad's labels from that pad's frame (per frame one pad
drawn at random, left or right, each with its own labels; validation scores both). Images go through the dataset's `ImageTransform` (train=True while
training, train=False for validation: what the policy sees). The split is by episode; the report
has per-label validation R^2 and RMSE for the encoders and for predicting the training mean.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from gelfusion import schema
from gelfusion.collect import expert_options
from gelfusion.config import (
    DEFAULT_SIZE,
    ExperimentConfig,
    PolicyConfig,
    load_preset,
    recipe_pretrain,
    wrist_render_size,
)
from gelfusion.data.transforms import Augmentation, ImageTransform, resize_frames
from gelfusion.errors import ConfigError
from gelfusion.models.encoder_file import save_encoders
from gelfusion.models.label_head import LabelHead, mlp
from gelfusion.models.normalizer import symexp, symlog
from gelfusion.models.tactile_encoder import ResNetAttentionPool
from gelfusion.models.vision_encoder import VisionEncoder
from gelfusion.sim import get_task, make_env
from gelfusion.sim.labels import SIDES
from gelfusion.sim.perturbation import BURST_RATE, Perturbation

PRETRAIN_SEED = 1000  # scenario seeds are PRETRAIN_SEED + --seed: never `gelfusion collect`'s 0
IMAGE_KEYS = (schema.CAMERA, schema.GEL_LEFT, schema.GEL_RIGHT)
NOISE_PHASES = ("all", "free_space")
MIN_PHASE_FRAMES = 20  # validation frames a phase needs for its own row in the report
# the metrics of a label no validation frame asks (a phase-only label on short episodes)
UNSCORED = dict.fromkeys(("r2", "rmse", "baseline_r2", "baseline_rmse"))


@dataclass
class PretrainConfig:
    """One pretraining run: data (episodes, DART noise) and optimisation (epochs, batch, lr)."""

    task: str
    preset: str = "gelfusion"
    size: str = DEFAULT_SIZE
    overrides: list[str] = field(default_factory=list)  # preset overrides (e.g. tiny networks)
    episodes: int = 60
    epochs: int = 4
    seed: int = 0
    workers: int = 1
    noise: float = 0.003  # m: std of a noise burst's offset of the executed TCP position
    width_noise: float = 0.001  # m: the same for the gripper width command
    noise_rate: float = (
        BURST_RATE  # per clean step: the chance a noise burst starts (`Perturbation`)
    )
    # "all": bursts in every phase (the frames cover every state, the noise stalls the experts in
    # their fine phases); "free_space": only where `gelfusion collect --dart-noise` puts them
    # (`Expert.FREE_SPACE_PHASES`), so the episodes run to their end
    noise_phases: str = "all"
    balance_phases: bool = False  # draw training frames so each expert phase weighs the same
    # insertion (m): the expert's descent lands up to this far beside the peg / it closes up to
    # this far off the peg's centre (`gelfusion collect --grasp-miss / --grasp-offset`), so the
    # frames show the peg beside the open fingers and carried off the TCP
    grasp_miss: float = 0.0
    grasp_offset: float = 0.0
    # insertion (m): the carry ends up to this far beside the hole, the lowered tip then slides
    # over it (`gelfusion collect --hole-miss`), so the frames show the peg beside the hole
    hole_miss: float = 0.0
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.01
    warmup_fraction: float = 0.05
    val_ratio: float = 0.15  # fraction of episodes held out (at least one)
    max_steps: int | None = None  # episode length limit; None = the task's
    hidden: int = 256  # width of the regression heads
    # m: the wrist's position labels (unit "m") regressed as S sign(d) log(1 + |d| / S), as
    # `policy.position_symlog` models the chunk, so a target's last centimetres weigh as much as the
    # decimetres of a far one; 0: in metres. Metrics are in metres either way.
    label_symlog: float = 0.0
    # ask each vision label only in the expert phases whose frames can show it (the task's
    # `LabelSpec.vision_phases`: insertion's hole once the peg is carried); validation scores all
    label_phases: bool = False

    def __post_init__(self):
        get_task(self.task)  # a one-line SimError for an unknown task
        checks = [
            (self.episodes >= 2, f"episodes={self.episodes} must be >= 2 (train and validation)"),
            (self.epochs >= 1, f"epochs={self.epochs} must be >= 1"),
            (self.workers >= 1, f"workers={self.workers} must be >= 1"),
            (self.batch_size >= 2, f"batch_size={self.batch_size} must be >= 2"),
            (self.seed >= 0, f"seed={self.seed} must be >= 0"),
            (
                all(math.isfinite(v) and 0 <= v <= 0.05 for v in (self.noise, self.width_noise)),
                f"noise={self.noise} and width_noise={self.width_noise} must be in [0, 0.05] m",
            ),
            (0 <= self.noise_rate <= 1, f"noise_rate={self.noise_rate} must be in [0, 1]"),
            (
                self.noise_phases in NOISE_PHASES,
                f"noise_phases={self.noise_phases!r} must be one of {', '.join(NOISE_PHASES)}",
            ),
            (0 < self.lr <= 1.0 and math.isfinite(self.lr), f"lr={self.lr} must be in (0, 1]"),
            (0 < self.val_ratio < 1, f"val_ratio={self.val_ratio} must be in (0, 1)"),
            (self.max_steps is None or self.max_steps >= 1, f"max_steps={self.max_steps} < 1"),
            (
                math.isfinite(self.label_symlog) and 0 <= self.label_symlog <= 1,
                f"label_symlog={self.label_symlog} must be in [0, 1] m (0: metres)",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(f"pretrain: {message}")
        self.expert_options()

    def expert_options(self) -> dict:
        """The scripted expert's insertion options (`gelfusion.collect.expert_options`), checked."""
        return expert_options(
            self.task,
            grasp_miss=self.grasp_miss,
            grasp_offset=self.grasp_offset,
            hole_miss=self.hole_miss,
        )

    @property
    def scenario_seed(self) -> int:
        return PRETRAIN_SEED + self.seed


# ----------------------------------------------------------------------------- data


def record_episode(
    env, expert, scenario, labeller, perturb: Perturbation, free_space_only: bool = False
) -> dict:
    """Play one noisy expert episode; per step (reset included) its frames, labels and the
    expert's phase when the frame was seen. `free_space_only`: noise only in the expert's
    `FREE_SPACE_PHASES`, as `gelfusion collect --dart-noise` has it."""
    obs, info = env.reset(seed=scenario.seed, options={"scenario": scenario})
    raw = env.unwrapped
    expert.reset(raw)
    rows: dict[str, list] = {
        k: [] for k in (*IMAGE_KEYS, "vision", "tactile_left", "tactile_right", "expert_phase")
    }

    def keep(obs, info):
        lab = labeller(raw, info)
        for k in IMAGE_KEYS:
            rows[k].append(obs[k])
        rows["vision"].append(lab.vision)
        for s in SIDES:
            rows[f"tactile_{s}"].append(lab.tactile[s])
        rows["expert_phase"].append(expert.phase)

    keep(obs, info)
    while True:
        action = expert.act(obs, info)
        active = not free_space_only or expert.phase in expert.FREE_SPACE_PHASES
        action = perturb(action, active=active)
        obs, _, terminated, truncated, info = env.step(action)
        keep(obs, info)
        if terminated or truncated:
            break
    out = {k: np.stack(v) for k, v in rows.items()}
    out["success"] = bool(info.get("success", False))
    out["phase"] = str(info.get("phase", ""))
    return out


def _plan(cfg: PretrainConfig) -> list:
    return get_task(cfg.task).train_scenarios(cfg.episodes, seed=cfg.scenario_seed)


def _episode(env, cfg: PretrainConfig, planned: list, i: int) -> dict:
    spec = get_task(cfg.task)
    labeller, _ = spec.labels()
    options = cfg.expert_options()
    expert = spec.expert_factory()(
        privileged_contact=True, seed=cfg.scenario_seed * 1_000_003 + i, **options
    )
    rng = np.random.default_rng([cfg.scenario_seed, i])
    perturb = Perturbation(rng, cfg.noise, cfg.width_noise, cfg.noise_rate)
    free_space_only = cfg.noise_phases == "free_space"
    return record_episode(env, expert, planned[i], labeller, perturb, free_space_only)


def _make_env(cfg: PretrainConfig):
    """The task's env; its wrist camera renders at the encoder's input where that is larger."""
    kwargs = {} if cfg.max_steps is None else {"max_episode_steps": cfg.max_steps}
    policy = load_preset(cfg.preset, cfg.size, cfg.overrides, task=cfg.task).policy
    camera = wrist_render_size(cfg.size, policy.camera_shape)
    return make_env(cfg.task, size=cfg.size, camera_size=camera, **kwargs)


_WORKER: dict = {}


def _worker_init(cfg: PretrainConfig) -> None:
    _WORKER.update(cfg=cfg, env=_make_env(cfg), planned=_plan(cfg))


def _worker_episode(i: int) -> dict:
    return _episode(_WORKER["env"], _WORKER["cfg"], _WORKER["planned"], i)


def collect_frames(cfg: PretrainConfig, progress: bool = True) -> list[dict]:
    """The noisy expert episodes of `cfg` (in plan order, however many workers)."""
    planned = _plan(cfg)
    bar = tqdm(
        total=cfg.episodes, desc=f"pretrain data {cfg.task}", unit="ep", disable=not progress
    )
    episodes = []
    try:
        if cfg.workers == 1:
            env = _make_env(cfg)
            try:
                for i in range(cfg.episodes):
                    episodes.append(_episode(env, cfg, planned, i))
                    bar.update(1)
            finally:
                env.close()
        else:
            ctx = mp.get_context("spawn")  # GL contexts and MuJoCo do not survive fork
            with ctx.Pool(min(cfg.workers, cfg.episodes), _worker_init, (cfg,)) as pool:
                for ep in pool.imap(_worker_episode, range(cfg.episodes)):
                    episodes.append(ep)
                    bar.update(1)
    finally:
        bar.close()
    return episodes


@dataclass
class Frames:
    """Frames and labels of a set of episodes, images at the policy's shapes (uint8 NHWC)."""

    camera: np.ndarray
    gel: dict[str, np.ndarray]
    vision: np.ndarray
    tactile: dict[str, np.ndarray]
    phase: np.ndarray  # (N,) str: the expert's phase at each frame

    def __len__(self) -> int:
        return len(self.vision)

    @classmethod
    def of(cls, episodes: list[dict], policy: PolicyConfig) -> Frames:
        cat = lambda k: np.concatenate([e[k] for e in episodes])  # noqa: E731
        return cls(
            camera=resize_frames(cat(schema.CAMERA), policy.camera_shape),
            gel={s: resize_frames(cat(f"gel_{s}_rgb"), policy.tactile_shape) for s in SIDES},
            vision=cat("vision"),
            tactile={s: cat(f"tactile_{s}") for s in SIDES},
            phase=cat("expert_phase"),
        )


def phase_weights(phase: np.ndarray) -> np.ndarray:
    """Per frame 1 / (frames of its phase), normalised: each phase draws an equal share."""
    _, inverse, counts = np.unique(phase, return_inverse=True, return_counts=True)
    w = 1.0 / counts[inverse]
    return w / w.sum()


class LabelCompander:
    """`symlog` on the label columns in metres (the others pass through), and its inverse."""

    def __init__(self, units: list[str], scale: float):
        self.metres = np.array([u == "m" for u in units])
        self.scale = scale

    def _map(self, y: np.ndarray, fn) -> np.ndarray:
        if self.scale <= 0 or not self.metres.any():
            return y
        out = y.astype(np.float32, copy=True)
        out[:, self.metres] = fn(torch.from_numpy(out[:, self.metres]), self.scale).numpy()
        return out

    def __call__(self, y: np.ndarray) -> np.ndarray:
        return self._map(y, symlog)

    def inverse(self, y: np.ndarray) -> np.ndarray:
        return self._map(y, symexp)


def split_episodes(n: int, val_ratio: float, seed: int) -> tuple[list[int], list[int]]:
    """Episode indices (train, val): a seeded shuffle, at least one episode on each side."""
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(n - 1, max(1, round(n * val_ratio)))
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


# ----------------------------------------------------------------------------- models


def tactile_trunk(policy: PolicyConfig) -> nn.Module:
    """The per-frame GelSight trunk exactly as `TactileEncoder.frames` builds it."""
    if policy.tactile.backbone == "vit":
        return VisionEncoder(policy.tactile.vit, policy.tactile_shape, False)
    return ResNetAttentionPool(policy.tactile, policy.tactile_shape)


def encode(trunk: nn.Module, frames: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) in [0, 1] -> (N, frame_dim) for either kind of trunk."""
    if isinstance(trunk, VisionEncoder):
        return trunk.encode_frames(frames)
    return trunk(frames)


class Standardizer:
    """Per-label mean and std of the training labels (std 1 for a constant label); with `asked`
    (N, V) bool, each label's over the frames that ask it."""

    def __init__(self, y: np.ndarray, asked: np.ndarray | None = None):
        if asked is None:
            mean, std = y.mean(axis=0), y.std(axis=0)
        else:
            cols = [y[asked[:, j], j] if asked[:, j].any() else y[:, j] for j in range(y.shape[1])]
            mean, std = np.array([c.mean() for c in cols]), np.array([c.std() for c in cols])
        self.mean = mean.astype(np.float32)
        self.std = np.where(std > 1e-8, std, 1.0).astype(np.float32)

    def __call__(self, y: np.ndarray) -> torch.Tensor:
        return torch.from_numpy((y - self.mean) / self.std)

    def inverse(self, z: torch.Tensor) -> np.ndarray:
        return z.numpy() * self.std + self.mean


def training_augmentation(cfg: ExperimentConfig) -> Augmentation:
    """What the policy's training set applies (`gelfusion.training.setup`)."""
    d = cfg.data
    jitter = {} if d.color_jitter else dict(brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0)
    return Augmentation(crop_ratio=d.crop_ratio, **jitter)


def transformed_images(transform: ImageTransform, frames: np.ndarray, train: bool) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float; in training each frame gets its own crop/jitter."""
    if not train:
        return transform(frames, train=False)
    return torch.cat([transform(frames[i : i + 1], train=True) for i in range(len(frames))])


# ----------------------------------------------------------------------------- metrics


def regression_metrics(
    y: np.ndarray, pred: np.ndarray, baseline: np.ndarray, asked: np.ndarray | None = None
) -> list[dict | None]:
    """Per column: R^2 and RMSE of `pred` and of the constant `baseline` (None where y is
    constant); with `asked` (N, V) bool, over the rows that ask the column (None if none does)."""
    out = []
    for j in range(y.shape[1]):
        rows = slice(None) if asked is None else asked[:, j]
        yj, pj = y[rows, j], pred[rows, j]
        if len(yj) == 0:
            out.append(None)
            continue
        sst = float(((yj - yj.mean()) ** 2).sum())
        row = {}
        for name, p in (("", pj), ("baseline_", np.full(len(yj), baseline[j]))):
            sse = float(((yj - p) ** 2).sum())
            row[f"{name}r2"] = None if sst <= 1e-12 else 1.0 - sse / sst
            row[f"{name}rmse"] = math.sqrt(sse / len(yj))
        out.append(row)
    return out


def metrics_by_phase(phase, y, pred, baseline, spec, asked=None) -> dict[str, dict]:
    """`regression_metrics` per expert phase with at least MIN_PHASE_FRAMES frames, each label
    with the std of its values in that phase (R^2 there is against the phase's own mean); a label
    that `asked` (N, V) leaves out of a phase has no entry there."""
    out = {}
    for ph in dict.fromkeys(phase):  # in the order the episodes meet them
        m = phase == ph
        if m.sum() < MIN_PHASE_FRAMES:
            continue
        rows = regression_metrics(y[m], pred[m], baseline)
        out[str(ph)] = {"frames": int(m.sum())} | {
            n: {"unit": u, "std": float(y[m, j].std()), **row}
            for j, ((n, u), row) in enumerate(zip(spec, rows))
            if asked is None or asked[m, j].all()
        }
    return out


def format_report(report: dict) -> str:
    """The per-label validation table (R^2 and RMSE, encoder vs labels mean)."""
    lines = [
        f"{'part':<8} {'label':<16} {'unit':<12} {'R2':>7} {'RMSE':>10} {'mean R2':>8} {'mean RMSE':>10}"
    ]
    fmt_r2 = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    fmt_rmse = lambda v, k: "-" if v is None else f"{v * k:.4g}"  # noqa: E731
    for part in ("vision", "tactile"):
        for name, m in report[part].items():
            scale, unit = (1000.0, "mm") if m["unit"] == "m" else (1.0, m["unit"])
            lines.append(
                f"{part:<8} {name:<16} {unit:<12} {fmt_r2(m['r2']):>7} {fmt_rmse(m['rmse'], scale):>10} "
                f"{fmt_r2(m['baseline_r2']):>8} {fmt_rmse(m['baseline_rmse'], scale):>10}"
            )
    phases = report.get("vision_by_phase", {})
    if phases:
        names = list(report["vision"])
        lines.append("")
        lines.append("vision RMSE / std of the label by expert phase (mm, or the label's unit)")
        lines.append(f"{'phase':<12} {'frames':>6} " + " ".join(f"{n:>11}" for n in names))
        for ph, row in phases.items():
            cells = []
            for n in names:
                if n not in row:  # not asked in this phase
                    cells.append("-".rjust(11))
                    continue
                k = 1000.0 if row[n]["unit"] == "m" else 1.0
                cells.append(f"{row[n]['rmse'] * k:.3g}/{row[n]['std'] * k:.3g}".rjust(11))
            lines.append(f"{ph:<12} {row['frames']:>6} " + " ".join(cells))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- training


@dataclass
class Pretrained:
    """The trained encoders, the resolved experiment config and the run's report."""

    vision: VisionEncoder
    tactile: nn.Module
    config: ExperimentConfig
    report: dict[str, Any]
    label_head: LabelHead | None = None  # the wrist labels, in their units, from the features


def train_encoders(
    cfg: PretrainConfig,
    episodes: list[dict],
    progress: bool = True,
) -> Pretrained:
    """Train vision encoder + tactile trunk on `episodes` (from `collect_frames`); deterministic."""
    exp = load_preset(cfg.preset, cfg.size, cfg.overrides, task=cfg.task)
    p = exp.policy
    _, label_spec = get_task(cfg.task).labels()
    train_ids, val_ids = split_episodes(len(episodes), cfg.val_ratio, cfg.seed)
    train = Frames.of([episodes[i] for i in train_ids], p)
    val = Frames.of([episodes[i] for i in val_ids], p)
    torch.manual_seed(cfg.seed)
    vision = VisionEncoder(p.vision, p.camera_shape, load_pretrained=False)
    tactile = tactile_trunk(p)
    vhead = mlp(vision.frame_dim, cfg.hidden, len(label_spec.vision))
    thead = mlp(tactile.frame_dim, cfg.hidden, len(label_spec.tactile))
    modules = nn.ModuleList([vision, tactile, vhead, thead])
    compand = LabelCompander([u for _, u in label_spec.vision], cfg.label_symlog)
    # (N, V): which labels each training frame is asked (`--label-phases`, the task's phase-only
    # labels); the standardisation of each label is over the frames that ask it
    asked_train = label_spec.asked(train.phase, every=cfg.label_phases)
    vstd = Standardizer(compand(train.vision), asked_train)
    tstd = Standardizer(np.concatenate([train.tactile[s] for s in SIDES]))
    aug = training_augmentation(exp)
    cam_tf, gel_tf = ImageTransform(schema.CAMERA, aug), ImageTransform(schema.GEL_LEFT, aug)

    from diffusers.optimization import get_cosine_schedule_with_warmup

    batch = min(cfg.batch_size, len(train))
    per_epoch = len(train) // batch
    total = per_epoch * cfg.epochs
    opt = torch.optim.AdamW(modules.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = get_cosine_schedule_with_warmup(opt, int(cfg.warmup_fraction * total), total)
    rng = np.random.default_rng(cfg.seed)
    losses: list[tuple[float, float]] = []
    t0 = time.perf_counter()
    modules.train()
    bar = tqdm(total=total, desc=f"pretrain {cfg.task}", unit="step", disable=not progress)
    weights = phase_weights(train.phase) if cfg.balance_phases else None
    # (N, V) 0/1 for the masked loss; None: every label of every frame (plain MSE)
    asked = None if asked_train.all() else torch.from_numpy(asked_train).float()
    for _ in range(cfg.epochs):
        # an epoch is len(train) frames either way; balanced: drawn with replacement
        order = (
            rng.permutation(len(train))
            if weights is None
            else rng.choice(len(train), size=len(train), p=weights)
        )
        for b in range(per_epoch):
            idx = np.sort(order[b * batch : (b + 1) * batch])
            cam = transformed_images(cam_tf, train.camera[idx], True)
            # one pad per frame, drawn at random: the trunk converges long before the ViT, and
            # both pads' frames cost 2x the ViT's step on a CPU
            right = rng.random(len(idx)) < 0.5
            pads = np.where(
                right[:, None, None, None], train.gel["right"][idx], train.gel["left"][idx]
            )
            gels = transformed_images(gel_tf, pads, True)
            v_target = vstd(compand(train.vision[idx]))
            t_target = tstd(
                np.where(right[:, None], train.tactile["right"][idx], train.tactile["left"][idx])
            )
            v_pred = vhead(vision.encode_frames(cam))  # (B, V)
            if asked is None:
                v_loss = nn.functional.mse_loss(v_pred, v_target)
            else:
                v_mask = asked[idx]
                v_loss = ((v_pred - v_target).square() * v_mask).sum() / v_mask.sum().clamp(min=1)
            t_loss = nn.functional.mse_loss(thead(encode(tactile, gels)), t_target)
            opt.zero_grad(set_to_none=True)
            (v_loss + t_loss).backward()
            nn.utils.clip_grad_norm_(modules.parameters(), 1.0)
            opt.step()
            sched.step()
            losses.append((v_loss.item(), t_loss.item()))
            bar.update(1)
            bar.set_postfix(vision=f"{v_loss:.3f}", tactile=f"{t_loss:.3f}")
    bar.close()
    train_seconds = time.perf_counter() - t0
    modules.eval()
    v_pred, t_pred = _predict(vision, tactile, vhead, thead, val, cam_tf, gel_tf)
    v_true = val.vision
    t_true = np.concatenate([val.tactile[s] for s in SIDES])
    v_pred = compand.inverse(vstd.inverse(v_pred))
    # the baseline, in the labels' units: each label's training mean (a phase-only label's over
    # the frames that ask it)
    v_mean = Standardizer(train.vision, label_spec.asked(train.phase, every=False)).mean
    # the phase-only labels are scored where they are asked; the others on every frame
    asked_val = label_spec.asked(val.phase, every=False)
    vm = regression_metrics(v_true, v_pred, v_mean, asked_val)
    by_phase = metrics_by_phase(val.phase, v_true, v_pred, v_mean, label_spec.vision, asked_val)
    tm = regression_metrics(t_true, tstd.inverse(t_pred), tstd.mean)
    k = max(1, min(10, len(losses) // 5))
    first, last = np.mean(losses[:k], axis=0), np.mean(losses[-k:], axis=0)
    report = {
        "task": cfg.task,
        "preset": cfg.preset,
        "size": cfg.size,
        "config": {k: v for k, v in asdict(cfg).items() if k != "task"},
        "scenario_seed": cfg.scenario_seed,
        "episodes": {
            "train": len(train_ids),
            "val": len(val_ids),
            "expert_success": float(np.mean([e["success"] for e in episodes])),
        },
        "frames": {"train": len(train), "val": len(val)},
        "steps": total,
        "train_seconds": train_seconds,
        "loss": {
            "vision_first": float(first[0]),
            "vision_last": float(last[0]),
            "tactile_first": float(first[1]),
            "tactile_last": float(last[1]),
        },
        "vision": {n: {"unit": u, **(m or UNSCORED)} for (n, u), m in zip(label_spec.vision, vm)},
        "vision_by_phase": by_phase,
        "tactile": {n: {"unit": u, **m} for (n, u), m in zip(label_spec.tactile, tm)},
    }
    label_head = LabelHead(vision.frame_dim, cfg.hidden, label_spec.vision, cfg.label_symlog)
    label_head.mlp.load_state_dict(vhead.state_dict())
    label_head.mean.copy_(torch.from_numpy(vstd.mean))
    label_head.std.copy_(torch.from_numpy(vstd.std))
    return Pretrained(vision, tactile, exp, report, label_head.eval())


@torch.no_grad()
def _predict(vision, tactile, vhead, thead, frames: Frames, cam_tf, gel_tf, batch: int = 256):
    """Standardised predictions on every frame (evaluation transform): (vision, tactile L then R)."""
    n = len(frames)
    v = [
        vhead(vision.encode_frames(transformed_images(cam_tf, frames.camera[i : i + batch], False)))
        for i in range(0, n, batch)
    ]
    t = [
        thead(encode(tactile, transformed_images(gel_tf, frames.gel[s][i : i + batch], False)))
        for s in SIDES
        for i in range(0, n, batch)
    ]
    return torch.cat(v), torch.cat(t)


def schedule(
    task: str, size: str, episodes: int | None = None, epochs: int | None = None
) -> tuple[int, int]:
    """(episodes, epochs) of a pretraining: those given, else the task recipe's
    (`gelfusion.config.recipe_pretrain`), else PretrainConfig's defaults."""
    recipe = recipe_pretrain(task, size)
    return (
        episodes or recipe.get("episodes", PretrainConfig.episodes),
        epochs or recipe.get("epochs", PretrainConfig.epochs),
    )


NOISE_FIELDS = ("noise", "noise_phases", "balance_phases")


def noise_recipe(task: str, size: str, **given) -> dict[str, Any]:
    """The pretraining's noise (`NOISE_FIELDS`, with `width_noise` a third of `noise`): each one
    given (not None), else the task recipe's, else PretrainConfig's default."""
    recipe = recipe_pretrain(task, size)
    out = {}
    for name in NOISE_FIELDS:
        value = given.get(name)
        out[name] = value if value is not None else recipe.get(name, getattr(PretrainConfig, name))
    return {**out, "width_noise": out["noise"] / 3}


def pretrain(cfg: PretrainConfig, out: str | Path, progress: bool = True) -> Pretrained:
    """Collect, train and write `out` (a `gelfusion-encoders/1` file); returns what was saved."""
    # a bad preset fails before the simulation
    load_preset(cfg.preset, cfg.size, cfg.overrides, task=cfg.task)
    t0 = time.perf_counter()
    episodes = collect_frames(cfg, progress)
    collect_seconds = time.perf_counter() - t0
    result = train_encoders(cfg, episodes, progress)
    result.report["collect_seconds"] = collect_seconds
    result.report["seconds"] = time.perf_counter() - t0
    save_encoders(
        out, result.vision, result.tactile, result.config.policy, result.report, result.label_head
    )
    return result
