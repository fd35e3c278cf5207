"""A data order that a checkpoint can resume mid-epoch, bit for bit, on any number of processes.

The order of epoch e is a permutation drawn from (seed, e) alone, and every sample carries its own
augmentation seed, so resuming at batch k of epoch e replays exactly what an uninterrupted run
would have seen, whatever the DataLoader workers or the process count did before the kill.
"""

from __future__ import annotations

import random
from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler


class EpochBatches(Sampler[list[tuple[int, int]]]):
    """Batches of (window index, sample seed) for one process of a data-parallel run.

    Each step takes `global_batch` windows of the epoch's permutation; process `rank` gets its
    contiguous share of `global_batch // world_size`. The incomplete last global batch is dropped,
    so every process does the same number of equally sized steps (DDP needs that). With `weights`
    ((num_samples,), non-negative) an epoch is `num_samples` windows drawn with replacement in
    proportion to them instead of a permutation, from the same (seed, epoch) generator.
    """

    def __init__(
        self,
        num_samples: int,
        global_batch: int,
        rank: int = 0,
        world_size: int = 1,
        seed: int = 0,
        shuffle: bool = True,
        weights: torch.Tensor | None = None,
    ):
        if global_batch % world_size:
            raise ValueError(f"{global_batch=} is not divisible by {world_size=}")
        if weights is not None:
            weights = torch.as_tensor(weights, dtype=torch.float64)
            if weights.shape != (num_samples,) or not bool((weights >= 0).all()):
                raise ValueError(f"weights must be ({num_samples},) and non-negative")
            if not float(weights.sum()) > 0:
                raise ValueError("weights are all zero")
        self.num_samples = num_samples
        self.global_batch = global_batch
        self.local_batch = global_batch // world_size
        self.rank = rank
        self.seed = seed
        self.shuffle = shuffle
        self.weights = weights
        self.epoch = 0
        self.start_batch = 0

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        """Select the epoch's order and the number of its batches already consumed."""
        self.epoch = epoch
        self.start_batch = start_batch

    def __len__(self) -> int:
        """Steps per epoch (for the whole epoch, whatever `start_batch` is)."""
        return self.num_samples // self.global_batch

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        if self.weights is not None:
            order = torch.multinomial(self.weights, self.num_samples, True, generator=g)
        elif self.shuffle:
            order = torch.randperm(self.num_samples, generator=g)
        else:
            order = torch.arange(self.num_samples)
        sample_seeds = torch.randint(0, 2**31 - 1, (self.num_samples,), generator=g)
        for b in range(self.start_batch, len(self)):
            lo = b * self.global_batch + self.rank * self.local_batch
            idx = order[lo : lo + self.local_batch]
            # a window drawn twice in a weighted epoch gets a seed per draw
            weighted = self.weights is not None
            seeds = sample_seeds[lo : lo + self.local_batch] if weighted else sample_seeds[idx]
            yield list(zip(idx.tolist(), seeds.tolist()))


class SeededSamples(Dataset):
    """Wraps a dataset so `ds[(i, seed)]` draws its augmentation from `seed` alone.

    The python, numpy and torch global generators are seeded for the call and restored after it,
    so the caller's random streams (diffusion noise) are untouched when loading in-process.
    """

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]):
        index, seed = key
        py_state, np_state = random.getstate(), np.random.get_state()
        with torch.random.fork_rng(devices=[]):
            random.seed(seed)
            np.random.seed(seed)
            torch.manual_seed(seed)
            try:
                return self.dataset[index]
            finally:
                random.setstate(py_state)
                np.random.set_state(np_state)


def take_over_weights(dataset, share: float, gates: str = "") -> torch.Tensor | None:
    """Window weights that draw `share` of an epoch from take-over episodes (intervention-weighted
    regression, `data.take_over_share`), those of `gates` only when named ("rim,hole"), spread
    evenly over those windows and the others' alike; None for share 0 (the uniform permutation)."""
    if share == 0:
        return None
    from gelfusion.dagger import takeover_gate
    from gelfusion.errors import ConfigError

    named = {g.strip() for g in gates.split(",") if g.strip()}
    sources, episode = np.unique(dataset.window_sources(), return_inverse=True)
    gate = [takeover_gate(s) for s in sources]  # once per distinct source, not per window
    taken = np.array([g is not None and (not named or g in named) for g in gate], bool)[episode]
    n = int(taken.sum())
    if n == 0 or n == len(taken):
        which = "no" if n == 0 else "only"
        of = f" of the gates {gates!r}" if named else ""
        raise ConfigError(
            f"data.take_over_share={share!r}: the training split of {dataset.store_path} has "
            f"{which} take-over windows{of} (episodes whose meta source is dagger:<gate>:<slot>)"
        )
    weights = np.where(taken, share / n, (1.0 - share) / (len(taken) - n))
    return torch.from_numpy(weights)
