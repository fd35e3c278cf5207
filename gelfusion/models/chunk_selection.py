"""Which of K sampled action chunks to execute: the one the others and the last plan agree with.

A diffusion head's chunks for one observation scatter around its modes (millimetres at a grasp
or over a hole), and a chunk drawn anew after every executed part may switch modes. Following
Bidirectional Decoding (Liu et al., 2024), the chosen chunk minimises the sum of two mean
distances: to the other candidates (consensus, a sample near the densest mode) and to what the
previously chosen chunk still planned for the same steps (coherence, weights `decay ** j`).
Distances are on the TCP position and the gripper width, in metres.
"""

from __future__ import annotations

import numpy as np

POSITION, WIDTH = slice(0, 3), 9  # in the 10-D action: xyz, 6D rotation, width


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per step distance between chunks (..., H, 10) and (..., H, 10) -> (..., H), metres."""
    pos = np.linalg.norm(a[..., POSITION] - b[..., POSITION], axis=-1)
    return pos + np.abs(a[..., WIDTH] - b[..., WIDTH])


def select_chunk(
    candidates: np.ndarray, previous: np.ndarray | None = None, decay: float = 0.5
) -> int:
    """Index into candidates (K, H, 10) of the chunk to execute.

    `previous` (M, 10) is what the last executed chunk still planned from this step on (M <= H),
    or None (the first plan of an episode, or nothing left): then consensus alone decides.
    """
    candidates = np.asarray(candidates, dtype=np.float64)
    K = candidates.shape[0]
    if K == 1:
        return 0
    # (K, K, H) step distances between every pair; a candidate's own row is 0
    pair = _distances(candidates[:, None], candidates[None, :])
    consensus = pair.mean(-1).sum(1) / (K - 1)  # (K,)
    score = consensus
    if previous is not None and len(previous):
        m = min(len(previous), candidates.shape[1])
        weights = decay ** np.arange(m)
        step = _distances(candidates[:, :m], np.asarray(previous, dtype=np.float64)[None, :m])
        score = score + (step * weights).sum(1) / weights.sum()
    return int(np.argmin(score))
