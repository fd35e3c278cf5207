"""Synthetic episode stores for tests and benchmarks: smooth pose trajectories and textured frames
that move with them (so crops, padding and resizing are visible), in the schema's layout."""

from __future__ import annotations

import os

import numpy as np

from gelfusion.data.episodes import EpisodeMeta, EpisodeStore
from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER, TIMESTAMP


def synthetic_episode(
    length: int,
    rng: np.random.Generator,
    camera_size: tuple[int, int] = (96, 96),
    tactile_size: tuple[int, int] | None = (64, 64),
    fps: float = 10.0,
) -> dict[str, np.ndarray]:
    """One episode: a random smooth pose path and images whose texture shifts with the pose."""
    t = np.arange(length)
    phase = rng.uniform(0, 2 * np.pi, 3)
    pos = 0.1 * np.sin(0.05 * t[:, None] + phase) + rng.normal(0, 0.1, 3)  # metres
    rot = 0.3 * np.sin(0.03 * t[:, None] + phase[::-1])  # axis-angle, rad
    grip = 0.04 + 0.03 * np.sin(0.1 * t + phase[0])[:, None]  # metres
    ep = {
        EEF_POS: pos.astype(np.float32),
        EEF_ROT: rot.astype(np.float32),
        GRIPPER: grip.astype(np.float32),
        TIMESTAMP: t / fps,
    }
    sizes = {CAMERA: camera_size}
    if tactile_size is not None:
        sizes.update({GEL_LEFT: tactile_size, GEL_RIGHT: tactile_size})
    for key, (h, w) in sizes.items():
        base = rng.integers(0, 256, (h + 16, w + 16, 3), dtype=np.uint8)
        shift = (8 + 7 * np.sin(0.1 * t + phase[1])).astype(int)
        ep[key] = np.stack([base[s : s + h, s : s + w] for s in shift])
    return ep


def make_synthetic_store(
    path: str | os.PathLike,
    n_episodes: int = 4,
    episode_length: int | tuple[int, int] = 20,
    camera_size: tuple[int, int] = (96, 96),
    tactile_size: tuple[int, int] | None = (64, 64),
    seed: int = 0,
    overwrite: bool = True,
    image_compressor=None,
) -> EpisodeStore:
    """Create a store of `n_episodes` synthetic episodes (length fixed or uniform in a range)."""
    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path, image_compressor=image_compressor, overwrite=overwrite)
    for i in range(n_episodes):
        n = (
            episode_length
            if isinstance(episode_length, int)
            else int(rng.integers(*episode_length))
        )
        ep = synthetic_episode(n, rng, camera_size, tactile_size)
        store.append_episode(
            ep, EpisodeMeta(task="synthetic", seed=seed * 1000 + i, source="synthetic")
        )
    return store
