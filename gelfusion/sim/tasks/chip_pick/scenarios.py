"""Chip scenarios: the population of chips (size visible, stiffness only felt) and the test set."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# --- chip population (metres, N/m) ---
LENGTH_RANGE = (0.046, 0.062)  # apex-to-apex along the grasp axis (world y)
WIDTH_RATIO_RANGE = (0.70, 0.85)  # lateral extent / length
SADDLE_RANGE = (0.004, 0.007)  # the ends rise (and the sides drop) this much from the centre
STIFFNESS_RANGE = (400.0, 4000.0)  # the chip's own spring, log-uniform; invisible to the camera


@dataclass
class Scenario:
    """One chip: its size (visible), its stiffness (only felt), and the seed of the episode."""

    seed: int
    category: str  # "<small|medium|large>-<soft|medium|stiff>"
    length: float  # m, end to end along the grasp axis
    width: float  # m, lateral extent
    saddle: float  # m, rise of the ends above the centre
    stiffness: float  # N/m, the chip's spring between its halves

    def to_dict(self) -> dict:
        return asdict(self)


def categorize(length: float, stiffness: float) -> str:
    lo, hi = LENGTH_RANGE
    t = (length - lo) / (hi - lo)
    size = "small" if t < 1 / 3 else "medium" if t < 2 / 3 else "large"
    s = np.log(stiffness / STIFFNESS_RANGE[0]) / np.log(STIFFNESS_RANGE[1] / STIFFNESS_RANGE[0])
    stiff = "soft" if s < 1 / 3 else "medium" if s < 2 / 3 else "stiff"
    return f"{size}-{stiff}"


def make_scenario(seed: int, length_u: float, stiff_u: float, rng: np.random.Generator) -> Scenario:
    """A chip from unit coordinates of its size and (log) stiffness, plus random shape details."""
    length = LENGTH_RANGE[0] + length_u * (LENGTH_RANGE[1] - LENGTH_RANGE[0])
    k0, k1 = STIFFNESS_RANGE
    stiffness = float(k0 * (k1 / k0) ** stiff_u)
    width = length * rng.uniform(*WIDTH_RATIO_RANGE)
    saddle = rng.uniform(*SADDLE_RANGE)
    return Scenario(
        int(seed),
        categorize(length, stiffness),
        float(length),
        float(width),
        float(saddle),
        stiffness,
    )


def sample_scenario(rng: np.random.Generator, seed: int = 0) -> Scenario:
    return make_scenario(seed, rng.uniform(), rng.uniform(), rng)


def train_scenarios(n: int = 50, seed: int = 0) -> list[Scenario]:
    """The demonstrations' chips: sizes and log-stiffnesses uniform over their ranges (paper: 50)."""
    rng = np.random.default_rng(seed)
    return [sample_scenario(rng, seed=seed * 100_000 + i) for i in range(n)]


def _latin_hypercube(lhs_seed: int, first_seed: int, n: int = 10) -> list[Scenario]:
    """n chips covering every size and stiffness n-tile once; episode seeds first_seed + i."""
    rng = np.random.default_rng(lhs_seed)
    size_u = (rng.permutation(n) + rng.uniform(size=n)) / n
    stiff_u = (rng.permutation(n) + rng.uniform(size=n)) / n
    return [make_scenario(first_seed + i, size_u[i], stiff_u[i], rng) for i in range(n)]


def test_scenarios() -> list[Scenario]:
    """20 evaluation trials: the paper's 10 (a Latin hypercube over size x stiffness, seed 2025,
    episode seeds 9000..9009), then a second hypercube of 10 (seed 2026, episode seeds
    9010..9019), so each half covers every size and stiffness decile once. The paper's ten trials
    leave a 95 % interval 50 points wide; twenty narrow it, and the first ten stay the paper's."""
    return _latin_hypercube(2025, 9000) + _latin_hypercube(2026, 9010)
