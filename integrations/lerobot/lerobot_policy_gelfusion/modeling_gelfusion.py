"""GelFusionPolicy for LeRobot: `gelfusion.models.policy.GelFusionPolicy` behind LeRobot's policy API.

LeRobot batches carry `observation.images.*` (B, T, 3, H, W) in [0, 1], `observation.state`
(B, T, 7) and `action` (B, 16, 10); they are renamed to gelfusion's keys and the wrapped model
computes its own diffusion loss. Edge frames are padded by repetition in both libraries, so the
`*_is_pad` masks change nothing. The normaliser (relative poses) is fitted on the dataset's
low-dim columns when the policy is created for training, exactly as `gelfusion train` fits it.
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
import torch.nn.functional as F
from lerobot.policies import PreTrainedPolicy
from safetensors.torch import load_file

from gelfusion.models.policy import CONFIG_FILE as GELFUSION_CONFIG
from gelfusion.models.policy import GelFusionPolicy as GelFusionModel
from gelfusion.schema import ACTION, CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER

from .configuration_gelfusion import GelFusionConfig

STATE_SLICES = {EEF_POS: slice(0, 3), EEF_ROT: slice(3, 6), GRIPPER: slice(6, 7)}
WEIGHTS = "model.safetensors"
PREFIX = "model."  # the wrapped network's state-dict prefix inside this policy


def lowdim_windows(
    state: np.ndarray,
    action: np.ndarray,
    episode: np.ndarray,
    n_obs_steps: int,
    stride: int,
    horizon: int,
) -> dict:
    """Every frame's observation and action windows over (N, 7) state and (N, 10) actions,
    clamped at episode edges: the normaliser's fitting data, as SequenceDataset builds it."""
    n = len(state)
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], n]
    first = np.repeat(starts, ends - starts)
    last = np.repeat(ends - 1, ends - starts)
    t = np.arange(n)
    obs_idx = np.maximum(
        t[:, None] - stride * np.arange(n_obs_steps - 1, -1, -1)[None], first[:, None]
    )
    act_idx = np.minimum(t[:, None] + np.arange(horizon)[None], last[:, None])
    s = torch.from_numpy(state[obs_idx].astype(np.float32))
    obs = {k: s[..., sl] for k, sl in STATE_SLICES.items()}
    return {"obs": obs, ACTION: torch.from_numpy(action[act_idx].astype(np.float32))}


def read_lowdim(root: Path, state_key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(state, action, episode_index) of every frame of a local LeRobot dataset, in index order."""
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/chunk-*/file-*.parquet to fit the normaliser on")
    columns = [state_key, ACTION, "episode_index", "index"]
    table = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])
    order = np.argsort(table.column("index").to_numpy())
    state = np.stack(table.column(state_key).to_numpy(zero_copy_only=False))[order]
    action = np.stack(table.column(ACTION).to_numpy(zero_copy_only=False))[order]
    return state, action, table.column("episode_index").to_numpy()[order]


class GelFusionPolicy(PreTrainedPolicy):
    """LeRobot's `gelfusion` policy type."""

    config_class = GelFusionConfig
    name = "gelfusion"

    def __init__(self, config: GelFusionConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.experiment = config.experiment()
        p = self.experiment.policy
        self.model = GelFusionModel(p, load_pretrained=not config.pretrained_path)
        if dataset_meta is not None and not config.pretrained_path:
            state, action, episode = read_lowdim(dataset_meta.root, config.state_key)
            self.model.fit_normalizer(
                lowdim_windows(
                    state, action, episode, p.n_obs_steps, p.obs_stride, p.action_horizon
                )
            )
        self.reset()

    # ------------------------------------------------------------------ LeRobot API

    def get_optim_params(self):
        t = self.experiment.train
        return self.model.parameter_groups(t.lr, t.vision_lr, t.weight_decay)

    def reset(self) -> None:
        p = self.experiment.policy
        window = len(self.config.observation_delta_indices) * p.obs_stride
        self._history: dict[str, deque] = {}
        self._window = window
        self._action_queue: deque = deque(maxlen=self.config.n_action_steps)
        self.model.reset()

    def gelfusion_obs(self, batch: dict) -> dict[str, torch.Tensor]:
        """LeRobot keys, (B, T, ...) windows -> the wrapped model's observation dict."""
        c, p = self.config, self.experiment.policy
        state = batch[c.state_key][:, -p.n_obs_steps :]
        obs = {k: state[..., sl] for k, sl in STATE_SLICES.items()}
        obs[CAMERA] = _resize(batch[c.camera_key][:, -p.n_obs_steps :], p.camera_shape)
        if p.uses_tactile_images:
            for key, lerobot_key in ((GEL_LEFT, c.gel_left_key), (GEL_RIGHT, c.gel_right_key)):
                obs[key] = _resize(batch[lerobot_key][:, -p.tactile_obs_steps :], p.tactile_shape)
        return obs

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        loss, info = self.model.compute_loss(
            {"obs": self.gelfusion_obs(batch), ACTION: batch[ACTION]}
        )
        out = {"loss": float(loss.detach())}
        if "attention_weights" in info:
            for name, w in zip(
                ("w_vision", "w_gel_left", "w_gel_right"), info["attention_weights"]
            ):
                out[name] = float(w)
        return loss, out

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """(B, 16, 10) absolute actions from (B, T, ...) windows, or from single frames (B, ...),
        which are repeated to fill the window (gelfusion pads a short history the same way)."""
        steps = len(self.config.observation_delta_indices)
        windows = {}
        for key in self.config.required_keys():
            x = batch[key]
            single = x.ndim == (4 if key != self.config.state_key else 2)
            windows[key] = x.unsqueeze(1).expand(-1, steps, *x.shape[1:]) if single else x
        return self.model.predict_action(self.gelfusion_obs(windows))

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        """One action per call from a queue refilled every `n_action_steps` with a new chunk."""
        self.eval()
        for key in self.config.required_keys():
            hist = self._history.setdefault(key, deque(maxlen=self._window))
            hist.append(batch[key])
        if not self._action_queue:
            stride = self.experiment.policy.obs_stride
            windows = {}
            for key, hist in self._history.items():
                frames = list(hist)
                idx = [max(len(frames) - 1 - stride * i, 0) for i in range(self._window // stride)]
                windows[key] = torch.stack([frames[i] for i in reversed(idx)], dim=1)
            chunk = self.predict_action_chunk(windows)
            self._action_queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._action_queue.popleft()


def _resize(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, T, 3, H, W) -> (B, T, 3, h, w), antialiased bilinear when the sizes differ."""
    if tuple(images.shape[-2:]) == tuple(size):
        return images
    b, t = images.shape[:2]
    out = F.interpolate(images.flatten(0, 1).float(), size=size, mode="bilinear", antialias=True)
    return out.unflatten(0, (b, t))


# ---------------------------------------------------------------------- back to gelfusion


def load_gelfusion_policy(pretrained_dir: str | Path, device: str = "cpu") -> GelFusionModel:
    """The gelfusion policy inside a LeRobot checkpoint (`.../pretrained_model`), weights and
    fitted normaliser included, in eval mode."""
    pretrained_dir = Path(pretrained_dir)
    config = GelFusionConfig.from_pretrained(pretrained_dir)
    if not isinstance(config, GelFusionConfig):
        raise ValueError(f"{pretrained_dir}: a {config.type!r} checkpoint, not gelfusion")
    state = load_file(str(pretrained_dir / WEIGHTS), device=device)
    inner = {k[len(PREFIX) :]: v for k, v in state.items() if k.startswith(PREFIX)}
    model = GelFusionModel(config.experiment().policy, load_pretrained=False)
    model.load_state_dict(inner, strict=True)
    return model.to(device).eval()


def save_as_gelfusion(pretrained_dir: str | Path, out: str | Path) -> Path:
    """Rewrite a LeRobot checkpoint as gelfusion's `save_pretrained` layout (`gelfusion eval
    --policy OUT` reads it); returns `out`."""
    config = GelFusionConfig.from_pretrained(Path(pretrained_dir))
    model = load_gelfusion_policy(pretrained_dir)
    out = model.save_pretrained(out, experiment_config=config.experiment())
    data = json.loads((out / GELFUSION_CONFIG).read_text())
    data["source"] = {"lerobot_checkpoint": str(Path(pretrained_dir).resolve())}
    (out / GELFUSION_CONFIG).write_text(json.dumps(data, indent=2))
    return out
