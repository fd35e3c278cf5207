"""Peg-insertion scenarios: the paper's Table 2 for training, its 12 fixed + 8 random test trials."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from gelfusion.sim.tasks.insertion.scene import (
    BOX_CORNER,
    BOX_HALF,
    PEG_FIXED_RADIUS,
    PEG_MAX_RADIUS,
)

TABLE2 = {  # rotation (deg) -> box centre (m), 10 demonstrations each, plus 10 "any"
    0: (-BOX_CORNER, -BOX_CORNER),
    90: (BOX_CORNER, -BOX_CORNER),
    180: (-BOX_CORNER, BOX_CORNER),
    270: (BOX_CORNER, BOX_CORNER),
}
CONTACT_FRACTION = 1 / 3  # the paper's data: 67% visual alignment, 33% contact-corrected


@dataclass
class Scenario:
    """One insertion episode. `align_error` is the expert's coarse visual hole-estimate error.

    It decides whether the scripted expert's visual alignment is good enough (a few tenths of a
    millimetre) or lands the peg on the rim (2.5-5 mm) and needs contact-triggered correction,
    so that scenario sets reproduce the paper's 67 / 33 mix. The policy never sees it.
    """

    seed: int
    category: str  # "rot0" .. "rot270", "random" (training); "fixed", "random" (test)
    peg_xy: tuple[float, float]
    box_xy: tuple[float, float]
    box_yaw: float  # rad
    align_error: tuple[float, float] = (0.0, 0.0)
    contact_corrected: bool = False  # the expert is expected to touch the box before the hole
    params: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _align_error(rng: np.random.Generator, contact: bool) -> tuple[float, float]:
    magnitude = rng.uniform(0.0025, 0.005) if contact else rng.uniform(0.0, 0.0008)
    angle = rng.uniform(0, 2 * np.pi)
    return (float(magnitude * np.cos(angle)), float(magnitude * np.sin(angle)))


def _box_clear_of(peg_xy, box_xy, margin: float = 0.04) -> bool:
    return float(np.linalg.norm(np.subtract(peg_xy, box_xy))) > BOX_HALF * np.sqrt(2) + margin


def _random_peg(rng: np.random.Generator) -> tuple[float, float]:
    r = np.sqrt(rng.uniform(0.05**2, PEG_MAX_RADIUS**2))
    a = rng.uniform(-np.pi, np.pi)
    return (float(r * np.cos(a)), float(r * np.sin(a)))


def _sample(rng: np.random.Generator, seed: int, category: str, contact: bool) -> Scenario:
    """A scenario of one Table 2 row ("rot0".."rot270" with 1 cm placement jitter, or "random")."""
    while True:
        peg = _random_peg(rng)
        if category == "random":
            box = tuple(float(v) for v in rng.uniform(-BOX_CORNER, BOX_CORNER, size=2))
            yaw = float(rng.uniform(0, 2 * np.pi))
        else:
            rot = int(category[3:])
            box = tuple(float(v + rng.uniform(-0.01, 0.01)) for v in TABLE2[rot])
            yaw = float(np.deg2rad(rot + rng.uniform(-3, 3)))
        if _box_clear_of(peg, box):
            break
    return Scenario(seed, category, peg, box, yaw, _align_error(rng, contact), contact)


def train_scenarios(
    n: int = 50, seed: int = 0, contact_fraction: float = CONTACT_FRACTION
) -> list[Scenario]:
    """Demonstration scenarios with the paper's Table 2 mix (a fifth per row) and 1/3 contact
    (`contact_fraction`: another share of contact-corrected scenarios)."""
    rng = np.random.default_rng(seed)
    rows = [f"rot{r}" for r in TABLE2] + ["random"]
    categories = [rows[i * len(rows) // n] for i in range(n)]
    n_contact = int(round(n * contact_fraction))
    contact = np.zeros(n, dtype=bool)
    contact[rng.permutation(n)[:n_contact]] = True
    return [_sample(rng, seed * 100_003 + i, categories[i], bool(contact[i])) for i in range(n)]


def test_scenarios() -> list[Scenario]:
    """The paper's 20 evaluation trials: 12 fixed (peg at +60/0/-60 degrees, 15 cm from the base
    x box at its Table 2 corner, turned 0/90/180/270) and 8 random within the data distribution.
    Every third trial has a contact-level expert alignment error (6 of 20)."""
    rng = np.random.default_rng(2025)
    out = []
    for i, (peg_deg, rot) in enumerate((a, r) for a in (60, 0, -60) for r in TABLE2):
        peg = PEG_FIXED_RADIUS * np.array(
            [np.cos(np.deg2rad(peg_deg)), np.sin(np.deg2rad(peg_deg))]
        )
        contact = i % 3 == 2
        out.append(
            Scenario(
                seed=10_000 + i,
                category="fixed",
                peg_xy=(float(peg[0]), float(peg[1])),
                box_xy=TABLE2[rot],
                box_yaw=float(np.deg2rad(rot)),
                align_error=_align_error(rng, contact),
                contact_corrected=contact,
                params={"peg_angle_deg": peg_deg, "box_rotation_deg": rot},
            )
        )
    for j in range(8):
        i = 12 + j
        out.append(_sample(rng, 10_000 + i, "random", i % 3 == 2))
    return out


def sample_scenario(seed: int) -> Scenario:
    """The scenario `reset(seed=s)` plays without one: a Table 2 row and the 1/3 contact mix."""
    rng = np.random.default_rng(seed)
    rows = [f"rot{r}" for r in TABLE2] + ["random"]
    category = rows[int(rng.integers(len(rows)))]
    return _sample(rng, seed, category, bool(rng.random() < CONTACT_FRACTION))
