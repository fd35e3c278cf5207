"""SequenceDataset: observation/action windows over an EpisodeStore, as Diffusion Policy / UMI do.

Each frame t of an episode is one sample: the observation window is the T frames ending at t
(`obs_stride` apart; before the episode starts the first frame repeats) and the action window is
the 16 actions starting at t (after the episode ends the last action repeats). Actions are
absolute (the policy makes them relative to the last observed pose). A store without an `action`
key gets actions derived from the poses: action[t] = [pos, rot6d, gripper] of frame t + 1 (the
next pose is the target reached from t; `derived_action_offset=0` gives UMI's action[t] = pose[t]).
"""

from __future__ import annotations

import copy
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from gelfusion.data.episodes import EpisodeStore
from gelfusion.data.transforms import Augmentation, ImageTransform, resize_frames, window_indices
from gelfusion.data.validation import frame_error
from gelfusion.errors import ConfigError, DatasetError
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.schema import (
    ACTION,
    ACTION_DIM,
    ACTION_HORIZON,
    EEF_POS,
    EEF_ROT,
    GRIPPER,
    IMAGE_KEYS,
    PROPRIO_KEYS,
    TACTILE_KEYS,
)

log = logging.getLogger(__name__)

DEFAULT_CACHE_BYTES = 8 << 30  # decoded frames of a store up to this size are kept in memory


def split_episodes(n_episodes: int, val_ratio: float, seed: int) -> np.ndarray:
    """Boolean validation mask over episodes, as DP's `get_val_mask`: at least one validation and
    one training episode whenever val_ratio > 0 and there are two or more episodes."""
    mask = np.zeros(n_episodes, dtype=bool)
    if val_ratio <= 0 or n_episodes < 2:
        return mask
    n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
    mask[np.random.default_rng(seed).choice(n_episodes, size=n_val, replace=False)] = True
    return mask


def derive_actions(store: EpisodeStore, offset: int = 1) -> np.ndarray:
    """(N, 10) absolute actions from poses: frame min(t + offset, episode end - 1)'s pose."""
    pos = store.read(EEF_POS).astype(np.float64)
    rot6d = axis_angle_to_rot6d(store.read(EEF_ROT).astype(np.float64))
    pose10 = np.concatenate([pos, rot6d, store.read(GRIPPER).astype(np.float64)], -1)
    ends = np.repeat(store.episode_ends, store.episode_lengths())  # each frame's episode end
    target = np.minimum(np.arange(store.n_frames) + offset, ends - 1)
    return pose10[target].astype(np.float32)


class SequenceDataset(Dataset):
    """Windows of observations and absolute actions for training a GelFusion policy."""

    def __init__(
        self,
        store: str | os.PathLike | EpisodeStore,
        image_sizes: Mapping[str, tuple[int, int]],
        lowdim_keys: Sequence[str] = PROPRIO_KEYS,
        n_obs_steps: int = 2,
        tactile_obs_steps: int | None = None,
        action_horizon: int = ACTION_HORIZON,
        obs_stride: int = 1,
        split: str = "train",
        val_ratio: float = 0.1,
        seed: int = 42,
        augment: bool | None = None,
        augmentation: Augmentation | None = None,
        derived_action_offset: int = 1,
        cache_bytes: int = DEFAULT_CACHE_BYTES,
    ):
        """
        image_sizes: image key -> (height, width) the policy expects, e.g. {"camera0_rgb": (96, 96),
            "gel_left_rgb": (64, 64), "gel_right_rgb": (64, 64)}; only these image keys are loaded.
        lowdim_keys: low-dim observation keys, (T_o, d) each.
        n_obs_steps: T_o, frames of the wrist camera and of the low-dim keys.
        tactile_obs_steps: T_t for the gel keys (long-horizon variants); default T_o.
        obs_stride: frames between consecutive observation steps (UMI's down-sampling).
        split: "train" or "val" (episode-level split drawn from `seed` with `val_ratio`).
        augment: random crop + colour jitter; default True for "train", False for "val".
        cache_bytes: keep decoded, resized frames in memory when they fit in this many bytes.
        """
        if split not in ("train", "val"):
            raise ConfigError(f"{split=} must be 'train' or 'val'")
        for name, v in [("n_obs_steps", n_obs_steps), ("action_horizon", action_horizon)]:
            if v < 1:
                raise ConfigError(f"{name}={v} must be >= 1")
        if obs_stride < 1:
            raise ConfigError(f"{obs_stride=} must be >= 1")
        unknown = [k for k in image_sizes if k not in IMAGE_KEYS]
        if unknown:
            raise ConfigError(f"image_sizes has non-image keys {unknown}; images are {IMAGE_KEYS}")
        self.store_path = Path(store.path if isinstance(store, EpisodeStore) else store)
        self.image_sizes = {k: (int(v[0]), int(v[1])) for k, v in image_sizes.items()}
        self.lowdim_keys = list(lowdim_keys)
        self.n_obs_steps = n_obs_steps
        self.tactile_obs_steps = tactile_obs_steps or n_obs_steps
        self.action_horizon = action_horizon
        self.obs_stride = obs_stride
        self.split, self.val_ratio, self.seed = split, val_ratio, seed
        self.augment = (split == "train") if augment is None else augment
        self.augmentation = augmentation or Augmentation()
        self.transforms = {k: ImageTransform(k, self.augmentation) for k in self.image_sizes}

        st = store if isinstance(store, EpisodeStore) else EpisodeStore(self.store_path)
        st.validate(required=tuple(self.image_sizes) + tuple(self.lowdim_keys))
        for key, (h, w) in self.image_sizes.items():
            stored = tuple(st.array(key).shape[1:3])
            if stored[0] * stored[1] < h * w:  # evaluation renders the larger shape instead
                log.warning(
                    "%s: %s frames are %dx%d px, upsampled to the policy's %dx%d (collect with"
                    " --camera-size %d %d to record them at that size)",
                    self.store_path,
                    key,
                    *stored,
                    h,
                    w,
                    h,
                    w,
                )
        if st.n_episodes == 0:
            raise DatasetError(f"{st.name}: the store has no episodes")
        self.episode_ends = st.episode_ends.copy()
        # (n_episodes,) meta source of every stored episode ("sim-expert", "dagger:rim:7", ...)
        self.sources = (
            np.array([str(v) for v in st.read_meta("source")], dtype=object)
            if "source" in st.meta_keys
            else np.full(st.n_episodes, "unknown", dtype=object)
        )
        self.lowdim = {k: st.read(k).astype(np.float32) for k in self.lowdim_keys}
        if ACTION in st:
            self.actions = st.read(ACTION).astype(np.float32)
            if self.actions.shape[1:] != (ACTION_DIM,):
                raise DatasetError(
                    f"{st.name}: data/action is {self.actions.shape}, expected (N, 10)"
                )
        else:
            self.actions = derive_actions(st, derived_action_offset)
            log.info(
                "%s: no action key; actions derived from eef poses (offset %d)",
                st.name,
                derived_action_offset,
            )

        self.val_mask = split_episodes(st.n_episodes, val_ratio, seed)
        episodes = np.flatnonzero(self.val_mask if split == "val" else ~self.val_mask)
        self.episodes = episodes
        self._set_windows(episodes)
        self.images, self._frame_source = self._load_images(st, cache_bytes)
        self._reader: tuple[int, EpisodeStore] | None = None
        self.features: dict[str, torch.Tensor] = {}  # (n_frames, d) or (views, n_frames, d)
        self.image_keys = list(self.image_sizes)  # the keys whose frames a sample carries
        if not isinstance(store, EpisodeStore):
            st.close()

    # ---- windows --------------------------------------------------------------------------
    @property
    def episode_starts(self) -> np.ndarray:
        """(n_episodes,) the first frame index of every stored episode."""
        return np.concatenate([[0], self.episode_ends[:-1]])

    def _set_windows(self, episodes: np.ndarray) -> None:
        """One sample per frame of the chosen episodes: its frame index and its episode bounds."""
        starts = self.episode_starts
        cur, first, last = [], [], []
        for e in episodes:
            s, t = int(starts[e]), int(self.episode_ends[e])
            cur.append(np.arange(s, t))
            first.append(np.full(t - s, s))
            last.append(np.full(t - s, t - 1))
        cat = (lambda xs: np.concatenate(xs)) if len(episodes) else (lambda xs: np.zeros(0, int))
        self.current, self.first, self.last = cat(cur), cat(first), cat(last)

    def window_sources(self) -> np.ndarray:
        """(len(self),) the meta source of each window's episode."""
        starts = self.episode_starts
        return self.sources[np.searchsorted(starts, self.current, side="right") - 1]

    def _obs_index(self, i: int, key: str) -> np.ndarray:
        horizon = self.tactile_obs_steps if key in TACTILE_KEYS else self.n_obs_steps
        return window_indices(int(self.current[i]), horizon, self.obs_stride, int(self.first[i]))

    def _action_index(self, i: int) -> np.ndarray:
        return np.minimum(self.current[i] + np.arange(self.action_horizon), self.last[i])

    def __len__(self) -> int:
        return len(self.current)

    # ---- images ---------------------------------------------------------------------------
    def _load_images(self, st: EpisodeStore, cache_bytes: int):
        """Decode + resize every frame once when they fit in memory; otherwise read per sample."""
        need = sum(st.n_frames * h * w * 3 for h, w in self.image_sizes.values())
        for key, size in self.image_sizes.items():
            stored = tuple(st.array(key).shape[1:3])
            if stored != size:
                when = (
                    "once on load" if need <= cache_bytes else "per sample (store too big to cache)"
                )
                log.info(
                    "%s: %s stored at %dx%d, resized %s to %dx%d",
                    st.name,
                    key,
                    *stored,
                    when,
                    *size,
                )
        if need > cache_bytes:
            log.info(
                "%s: %.1f GB of frames exceed the cache (%.1f GB): decoding per sample",
                st.name,
                need / 1e9,
                cache_bytes / 1e9,
            )
            return {}, "store"
        images = {}
        for key, size in self.image_sizes.items():
            out = np.empty((st.n_frames, *size, 3), dtype=np.uint8)
            arr = st.array(key)
            for e in range(st.n_episodes):
                s, t = st.episode_bounds(e)
                try:
                    frames = arr[s:t]
                except Exception:  # noqa: BLE001 - any codec/IO failure is a corrupt chunk
                    raise DatasetError(frame_error(st, key, arr, s, t)) from None
                out[s:t] = resize_frames(frames, size)  # one episode at a time bounds the peak
            images[key] = out
        return images, "cache"

    def _frames(self, key: str, idx: np.ndarray) -> np.ndarray:
        if self._frame_source == "cache":
            return self.images[key][idx]
        # Per-sample reads: one store handle per process (DataLoader workers fork).
        if self._reader is None or self._reader[0] != os.getpid():
            self._reader = (os.getpid(), EpisodeStore(self.store_path, validate=False))
        arr = self._reader[1].array(key)
        uniq, inverse = np.unique(idx, return_inverse=True)
        try:
            frames = np.stack([arr[int(j)] for j in uniq])[inverse]
        except Exception:  # noqa: BLE001 - any codec/IO failure is a corrupt chunk
            raise DatasetError(
                frame_error(self._reader[1], key, arr, int(uniq[0]), int(uniq[-1]) + 1)
            ) from None
        return resize_frames(frames, self.image_sizes[key])

    # ---- samples --------------------------------------------------------------------------
    def previous_frames(self) -> np.ndarray:
        """(n_frames,) for each stored frame, the frame one `obs_stride` earlier in its episode
        (itself at the episode's start): consecutive entries of every observation window."""
        starts = np.repeat(self.episode_starts, np.diff([0, *self.episode_ends]))
        return np.maximum(np.arange(len(starts)) - self.obs_stride, starts)

    def first_frames(self, key: str, max_episodes: int = 64) -> torch.Tensor:
        """(n, 3, h, w) float: the first frame of up to `max_episodes` of this split's episodes,
        evenly spaced, as the policy sees it at deployment (evaluation transform)."""
        starts = self.episode_starts[self.episodes]
        pick = np.unique(
            np.linspace(0, len(starts) - 1, min(max_episodes, len(starts))).astype(int)
        )
        return self.transforms[key](self._frames(key, starts[pick]), train=False)

    def spread_frames(self, key: str, max_frames: int = 4096) -> torch.Tensor:
        """(n, 3, h, w) float: up to `max_frames` frames evenly spaced over all of this split's
        episodes' frames, under the evaluation transform."""
        starts = self.episode_starts[self.episodes]
        ends = np.asarray(self.episode_ends)[self.episodes]
        frames = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends)])
        pick = np.unique(np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int))
        return self.transforms[key](self._frames(key, frames[pick]), train=False)

    def attach_features(self, tables: Mapping[str, torch.Tensor]) -> None:
        """Serve windows of per-frame tables (`key:features`, `key:dynamic`, `key:contact`)
        instead of frames: a window of `key:dynamic` is its T-1 consecutive pairs. The image keys
        that have a table are no longer loaded per sample. Tables of several views (V, n, d):
        an augmented sample draws one view per image key (its features, F_dyn and F_con alike),
        an unaugmented one takes view 0 (`training.features.frame_feature_tables`)."""
        self.features = dict(tables)
        covered = {name.rsplit(":", 1)[0] for name in tables}
        self.image_keys = [k for k in self.image_sizes if k not in covered]

    def __getitem__(self, i: int) -> dict:
        obs, views = {}, {}
        for name, table in self.features.items():
            key, kind = name.rsplit(":", 1)
            idx = self._obs_index(i, key)
            if table.ndim == 3:  # (V, n, d): one view per image key, 0 unaugmented
                if key not in views:
                    augmented = self.augment and len(table) > 1
                    views[key] = int(torch.randint(0, len(table), ())) if augmented else 0
                table = table[views[key]]
            obs[name] = table[idx[1:] if kind == "dynamic" else idx]  # (T, d) or (T - 1, 2)
        for key in self.image_keys:
            frames = self._frames(key, self._obs_index(i, key))  # (T, h, w, 3) uint8
            obs[key] = self.transforms[key](frames, train=self.augment)  # (T, 3, h, w)
        for key in self.lowdim_keys:
            obs[key] = torch.from_numpy(self.lowdim[key][self._obs_index(i, key)])
        action = torch.from_numpy(self.actions[self._action_index(i)])  # (16, 10)
        return {"obs": obs, "action": action}

    def get_lowdim_batch(self) -> dict:
        """All windows' low-dim obs and actions, no images: the normaliser's fitting data.
        {"obs": {key: (N, T_o, d)}, "action": (N, 16, 10)}, float32 tensors."""
        steps = self.n_obs_steps
        obs_idx = np.maximum(
            self.current[:, None] - self.obs_stride * np.arange(steps - 1, -1, -1)[None],
            self.first[:, None],
        )  # (N, T_o)
        act_idx = np.minimum(
            self.current[:, None] + np.arange(self.action_horizon)[None], self.last[:, None]
        )  # (N, 16)
        obs = {k: torch.from_numpy(self.lowdim[k][obs_idx]) for k in self.lowdim_keys}
        return {"obs": obs, "action": torch.from_numpy(self.actions[act_idx])}

    def get_validation_dataset(self) -> SequenceDataset:
        """The held-out episodes of the same split seed, without augmentation (shares the cache)."""
        val = copy.copy(self)
        val.split, val.augment = "val", False
        val.episodes = np.flatnonzero(self.val_mask)
        val._set_windows(val.episodes)
        val._reader = None
        return val

    def __repr__(self) -> str:
        return (
            f"SequenceDataset({self.store_path.name!r}, split={self.split}, "
            f"episodes={len(self.episodes)}, samples={len(self)}, augment={self.augment}, "
            f"images={self.image_sizes}, T_o={self.n_obs_steps}, T_t={self.tactile_obs_steps})"
        )
