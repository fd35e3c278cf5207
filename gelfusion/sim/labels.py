"""Privileged labels for encoder pretraining (`gelfusion pretrain`), shared by the tasks' `labels.py`.

A task's labels are two small float32 vectors per control step, read from the env's privileged
state: what the wrist camera must localise (in the TCP frame, metres) and, per GelSight pad, what
that pad's image shows (its normal force, its penetration map's statistics, the task's contact
forces). `pad_labels` is the part every task shares; `in_tcp` puts world points in the TCP frame.
Tactile statistics are in the pad image's own pixel grid, so one trunk serves both pads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gelfusion.errors import SimError

SIDES = ("left", "right")
# Per-pad statistics every task starts its tactile labels with (name, unit).
PAD_LABELS = (
    ("pad_force", "log1p N"),
    ("max_depth", "mm"),
    ("contact_area", "fraction"),
    ("centroid_u", "half-widths"),
    ("centroid_v", "half-heights"),
)


@dataclass(frozen=True)
class LabelSpec:
    """Names and units of a task's vision labels and of its per-pad tactile labels."""

    vision: tuple[tuple[str, str], ...]
    tactile: tuple[tuple[str, str], ...]
    # (vision label, the expert phases whose frames can show it): what `gelfusion pretrain
    # --label-phases` asks of each frame; a label not named here is asked in every phase
    vision_phases: tuple[tuple[str, tuple[str, ...]], ...] = ()
    # vision labels asked only in their `vision_phases` whatever `--label-phases` says, and
    # standardised over those frames: a target's last centimetres on a scale of their own
    phase_only: tuple[str, ...] = ()

    @property
    def vision_names(self) -> list[str]:
        return [n for n, _ in self.vision]

    @property
    def tactile_names(self) -> list[str]:
        return [n for n, _ in self.tactile]

    def asked(self, phase: np.ndarray, every: bool = True) -> np.ndarray:
        """(N, V) bool: which vision labels each frame (of expert phase `phase`, (N,)) is asked;
        `every=False`: only the `phase_only` labels keep to their phases."""
        phase = np.asarray(phase)
        mask = np.ones((len(phase), len(self.vision)), bool)
        names = self.vision_names
        for label, phases in self.vision_phases:
            if every or label in self.phase_only:
                mask[:, names.index(label)] = np.isin(phase, phases)
        return mask


@dataclass(frozen=True)
class Labels:
    """One step's labels: `vision` (V,) and `tactile[side]` (P,), float32."""

    vision: np.ndarray
    tactile: dict[str, np.ndarray]


def in_tcp(env, point) -> np.ndarray:
    """A world point (3,) in the TCP frame (metres; +z from the wrist towards the fingertips)."""
    pos, R = env.tcp_pose()
    return R.T @ (np.asarray(point, float) - pos)


def pad_labels(env, info: dict, side: str) -> list[float]:
    """PAD_LABELS of one pad: log1p of its normal force (N), the deepest indentation (mm), the
    fraction of the pad in contact and the contact's depth-weighted centroid in image coordinates
    (-1..1 across the image; 0 without contact)."""
    key = f"gel_{side}_penetration"
    if key not in info:
        raise SimError(f"{type(env).__name__}: labels need rendered pads (info has no {key!r})")
    pen = np.asarray(info[key], np.float64)
    h, w = pen.shape
    total = float(pen.sum())
    if total > 0:
        rows, cols = np.mgrid[0:h, 0:w]
        u = float((pen * cols).sum() / total) / ((w - 1) / 2) - 1.0
        v = float((pen * rows).sum() / total) / ((h - 1) / 2) - 1.0
    else:
        u = v = 0.0
    return [
        float(np.log1p(info[f"gel_{side}_force"])),
        1000.0 * float(pen.max()),
        float((pen > 0).mean()),
        u,
        v,
    ]


def make_labels(vision, tactile: dict[str, list[float]], spec: LabelSpec) -> Labels:
    """Pack and check one step's labels against the task's spec (lengths, finiteness)."""
    v = np.asarray(vision, np.float32)
    t = {s: np.asarray(tactile[s], np.float32) for s in SIDES}
    if v.shape != (len(spec.vision),) or any(x.shape != (len(spec.tactile),) for x in t.values()):
        raise SimError(
            f"labels do not match their spec: vision {v.shape}, tactile {t['left'].shape}"
        )
    if not (np.all(np.isfinite(v)) and all(np.all(np.isfinite(x)) for x in t.values())):
        raise SimError("labels are not finite")
    return Labels(v, t)
