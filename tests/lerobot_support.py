"""Shared by the LeRobot tests: the import gate and small stores in the schema's layout.

LeRobot needs Python >= 3.12, so on 3.11 (the core package's floor) these tests skip. CI sets
GELFUSION_REQUIRE_LEROBOT=1, which turns a missing LeRobot into a failure instead of a skip.
"""

from __future__ import annotations

import importlib
import os

import numpy as np
import pytest

from gelfusion.data.episodes import EpisodeMeta, EpisodeStore
from gelfusion.data.synthetic import synthetic_episode
from gelfusion.geometry import axis_angle_to_rot6d
from gelfusion.schema import (
    ACTION,
    DEMO_END_POSE,
    DEMO_START_POSE,
    DIFF_INTENSITY,
    EEF_POS,
    EEF_ROT,
    GRIPPER,
)


def require(module: str):
    """Import `module`, or skip (fail under GELFUSION_REQUIRE_LEROBOT=1) when it is missing."""
    if os.environ.get("GELFUSION_REQUIRE_LEROBOT") == "1":
        return importlib.import_module(module)
    return pytest.importorskip(module, reason="LeRobot needs Python >= 3.12 and the lerobot extra")


def make_store(path, lengths=(7, 11, 9), camera=(40, 48), tactile=(32, 32), seed=0, task="wipe"):
    """A store with every stream gelfusion writes (actions, demo poses, precomputed F_dyn)."""
    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path)
    for i, n in enumerate(lengths):
        ep = synthetic_episode(n, rng, camera, tactile)
        pos, rot, grip = ep[EEF_POS], ep[EEF_ROT], ep[GRIPPER]
        nxt = np.minimum(np.arange(n) + 1, n - 1)
        ep[ACTION] = np.concatenate(
            [pos[nxt], axis_angle_to_rot6d(rot[nxt].astype(np.float64)), grip[nxt]], -1
        ).astype(np.float32) + rng.normal(0, 1e-3, (n, 10)).astype(np.float32)
        pose6 = np.concatenate([pos[:1], rot[:1]], -1)
        ep[DEMO_START_POSE] = np.repeat(pose6, n, 0)
        ep[DEMO_END_POSE] = np.repeat(np.concatenate([pos[-1:], rot[-1:]], -1), n, 0)
        ep[DIFF_INTENSITY] = rng.random((n, 2)).astype(np.float32)
        store.append_episode(
            ep, EpisodeMeta(task=task, seed=100 + i, success=i != 1, source="sim-expert")
        )
    store.close()
    return path
