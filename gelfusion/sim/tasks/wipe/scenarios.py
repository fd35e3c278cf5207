"""Wiping scenarios (Appendix C.1, Table 1) and the ink they draw on the 60 x 42 cm whiteboard.

Board frame: origin at the centre of the board's surface, +x to the right (the wiping direction:
every pass is left to right), +y towards the board's "top" region, metres. Ink is a set of
hand-drawn strokes (polylines resampled every `INK_SPACING`); the env erases their sample points.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

BOARD_SIZE = (0.60, 0.42)  # m, x (wiping direction) by y
INK_SPACING = 0.005  # m between ink sample points along a stroke
INK_WIDTH = 0.008  # m, marker stroke width
REGIONS = {"top": (0.07, 0.14), "middle": (-0.035, 0.035), "bottom": (-0.14, -0.07)}
BOARD_HEIGHT_RANGE = (0.02, 0.10)  # m, board surface above the table: unknown to the robot
BOARD_PITCH_RANGE_DEG = (
    -1.0,
    1.0,
)  # slope along the pass: a fixed-height pass drifts 7 mm in 40 cm
START_GAP_RANGE = (0.03, 0.09)  # m, eraser-to-board gap at reset ("arbitrary initial height")
CATEGORIES = ("line", "arrow", "text", "shape")
# Table 1 of the paper: (category, region) -> demonstrations out of 50.
TABLE1 = {
    ("line", "top"): 10,
    ("line", "middle"): 10,
    ("line", "bottom"): 10,
    ("arrow", "top"): 5,
    ("arrow", "middle"): 5,
    ("arrow", "bottom"): 5,
    ("text", "middle"): 5,
}
SHAPES = ("sine", "zigzag", "arc", "arrow")
TEST_SEED = 20250  # the test set is fixed: same 20 scenarios for every method


@dataclass
class Scenario:
    """One wiping episode: board pose, start height and the ink to erase (board frame, metres)."""

    seed: int
    category: str  # "line" | "arrow" | "text" | "shape"
    region: str = "middle"  # "top" | "middle" | "bottom" | "any"
    board_height: float = 0.05  # m, surface height at the board centre
    board_pitch: float = 0.0  # rad, rotation about the board's y axis (height changes along x)
    start_gap: float = 0.05  # m, eraser bottom above the board at reset
    start_x: float = -0.28  # m, gripper's x at reset (board frame), near the left margin; it
    # varies so that the board's edge, when in view, does not give its height away by perspective
    start_y: float = 0.0  # m, gripper's y at reset (board frame)
    ink_x0: float = -0.2  # m, left end of the ink
    ink_y0: float = 0.0  # m, y of the left end
    ink_length: float = 0.4  # m, x extent
    ink_angle: float = 0.0  # rad, overall slope of the stroke in the board plane
    shape: str = "straight"  # for "shape": sine | zigzag | arc | arrow
    amplitude: float = 0.0  # m, for sine / zigzag / arc
    period: float = 0.2  # m, for sine / zigzag

    def to_dict(self) -> dict:
        return asdict(self)


def sample_scenario(rng: np.random.Generator, seed: int, category: str, region: str) -> Scenario:
    """A random scenario of one Table 1 cell (or "shape"/"any"): board pose, start height, ink."""
    lo, hi = REGIONS.get(region, (-0.10, 0.10))
    length = float(rng.uniform(0.36, 0.42))
    x0 = float(rng.uniform(-0.25, 0.25 - length))
    sc = Scenario(
        seed=seed,
        category=category,
        region=region,
        board_height=float(rng.uniform(*BOARD_HEIGHT_RANGE)),
        board_pitch=float(np.deg2rad(rng.uniform(*BOARD_PITCH_RANGE_DEG))),
        start_gap=float(rng.uniform(*START_GAP_RANGE)),
        start_x=float(rng.uniform(-0.30, -0.25)),
        start_y=float(rng.uniform(-0.05, 0.05)),
        ink_x0=x0,
        ink_y0=float(rng.uniform(lo, hi)),
        ink_length=length,
        ink_angle=float(np.deg2rad(rng.uniform(-3.0, 3.0))),
    )
    if category == "text":
        sc.ink_y0 = float(rng.uniform(-0.045, -0.015))  # baseline; letters are ~5 cm tall
        sc.ink_angle = float(np.deg2rad(rng.uniform(-1.5, 1.5)))
    if category == "shape":
        sc.shape = str(rng.choice(SHAPES))
        sc.amplitude = float(rng.uniform(0.012, 0.03))
        sc.period = float(rng.uniform(0.15, 0.3))
        sc.ink_y0 = float(rng.uniform(-0.10, 0.10))
    return sc


def train_scenarios(n: int = 50, seed: int = 0) -> list[Scenario]:
    """Demonstration scenarios in Table 1's proportions (exactly Table 1 for n = 50, a stratified
    pick of it for other n), shuffled."""
    rng = np.random.default_rng(seed)
    cells = [cell for cell, k in TABLE1.items() for _ in range(k)]  # 50 entries
    picks = [
        cells[(i * len(cells) // n) % len(cells)] if n <= len(cells) else cells[i % len(cells)]
        for i in range(n)
    ]
    order = rng.permutation(n)
    return [
        sample_scenario(rng, seed * 100_003 + int(i), *picks[int(i)])
        for i in order  # seeds distinct per episode
    ]


def test_scenarios() -> list[Scenario]:
    """The paper's 20 wiping trials: 15 straight lines (5 each in top/middle/bottom, random start
    positions) and 5 random shapes at arbitrary positions; board height, slope and initial height
    random for every trial. Fixed seed: the same set for every method."""
    rng = np.random.default_rng(TEST_SEED)
    out = []
    for i, region in enumerate(["top", "middle", "bottom"] * 5):
        out.append(sample_scenario(rng, TEST_SEED + i, "line", region))
    for i, shape in enumerate(("sine", "zigzag", "arc", "arrow", "sine")):
        sc = sample_scenario(rng, TEST_SEED + 15 + i, "shape", "any")
        sc.shape = shape  # one of each kind (sine twice) rather than five random picks
        out.append(sc)
    return out


# ---- ink ----------------------------------------------------------------------------------------

# Single-stroke glyphs in a unit box (x right, y up), one or more polylines each.
_ARC = np.linspace(0.0, 2.0 * np.pi, 33)
_GLYPHS: dict[str, list[np.ndarray]] = {
    "C": [
        np.c_[
            0.5 + 0.5 * np.cos(a := np.linspace(0.75, 2 * np.pi - 0.75, 20)), 0.5 + 0.5 * np.sin(a)
        ]
    ],
    "O": [np.c_[0.5 + 0.5 * np.cos(_ARC), 0.5 + 0.5 * np.sin(_ARC)]],
    "0": [np.c_[0.5 + 0.42 * np.cos(_ARC), 0.5 + 0.5 * np.sin(_ARC)]],
    "R": [
        np.array(
            [[0, 0], [0, 1], [0.7, 1], [0.95, 0.88], [1, 0.75], [0.95, 0.62], [0.7, 0.5], [0, 0.5]]
        ),
        np.array([[0.45, 0.5], [1, 0]]),
    ],
    "L": [np.array([[0, 1], [0, 0], [0.9, 0]])],
    "2": [
        np.array(
            [
                [0.05, 0.8],
                [0.25, 0.97],
                [0.6, 1],
                [0.9, 0.85],
                [0.92, 0.65],
                [0.6, 0.4],
                [0, 0],
                [1, 0],
            ]
        )
    ],
    "5": [
        np.array(
            [
                [0.95, 1],
                [0.1, 1],
                [0.05, 0.55],
                [0.5, 0.62],
                [0.9, 0.5],
                [0.95, 0.25],
                [0.7, 0.02],
                [0.3, 0],
                [0.02, 0.15],
            ]
        )
    ],
}


def _resample(poly: np.ndarray, spacing: float = INK_SPACING) -> np.ndarray:
    """Points every `spacing` metres along a polyline (both ends kept)."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.c_[np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])]


def _wobble(rng: np.random.Generator, n: int, amp: float) -> np.ndarray:
    """Smooth hand-drawn deviation (n, 2): a few low-frequency sinusoids."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    out = np.zeros((n, 2))
    for k in (1, 2, 3):
        out += rng.normal(0.0, amp / k, size=(1, 2)) * np.sin(
            np.pi * k * t + rng.uniform(0, np.pi, size=(1, 2))
        )
    return out


def _text_strokes(sc: Scenario, rng: np.random.Generator) -> list[np.ndarray]:
    """'CORL 2025' written left to right over ~ink_length, ~5 cm tall, each glyph slightly varied."""
    text = "CORL 2025"
    pitch = sc.ink_length / len(text)  # glyph advance
    strokes = []
    for i, ch in enumerate(text):
        if ch == " ":
            continue
        w = pitch * 0.75 * rng.uniform(0.9, 1.1)
        h = 0.05 * rng.uniform(0.9, 1.1)
        slant = rng.uniform(-0.15, 0.15)
        base = np.array([sc.ink_x0 + i * pitch, sc.ink_y0 + rng.uniform(-0.003, 0.003)])
        for poly in _GLYPHS[ch]:
            p = np.c_[poly[:, 0] * w + poly[:, 1] * h * slant, poly[:, 1] * h] + base
            strokes.append(p)
    return strokes


def ink_strokes(sc: Scenario) -> list[np.ndarray]:
    """The scenario's ink as polylines resampled every INK_SPACING, board frame (k_i, 2) each."""
    rng = np.random.default_rng([sc.seed, 17])
    x = np.linspace(0.0, sc.ink_length, 161)
    if sc.category == "text":
        strokes = _text_strokes(sc, rng)
    else:
        if sc.category == "shape" and sc.shape in ("sine", "zigzag", "arc"):
            u = 2.0 * np.pi * x / sc.period
            y = {
                "sine": sc.amplitude * np.sin(u),
                "zigzag": sc.amplitude * (2.0 / np.pi) * np.arcsin(np.sin(u)),
                "arc": sc.amplitude * (1.0 - (2.0 * x / sc.ink_length - 1.0) ** 2),
            }[sc.shape]
        else:
            y = np.zeros_like(x)
        main = np.c_[x, y] + _wobble(rng, len(x), 0.002)
        strokes = [main]
        if sc.category == "arrow" or sc.shape == "arrow":
            tip = main[-1]
            for side in (1.0, -1.0):
                ang = np.pi - side * np.deg2rad(rng.uniform(28.0, 40.0))
                length = rng.uniform(0.035, 0.05)
                strokes.append(np.stack([tip, tip + length * np.array([np.cos(ang), np.sin(ang)])]))
        c, s = np.cos(sc.ink_angle), np.sin(sc.ink_angle)
        rot = np.array([[c, -s], [s, c]])
        strokes = [p @ rot.T + np.array([sc.ink_x0, sc.ink_y0]) for p in strokes]
    return [_resample(p) for p in strokes]


def wipe_path(points: np.ndarray, xs: np.ndarray, window: float = 0.03) -> np.ndarray:
    """Eraser centre y to follow at each x: the middle of the ink's y extent within +-window."""
    ys = np.empty_like(xs)
    for i, xi in enumerate(xs):
        near = np.abs(points[:, 0] - xi) <= window
        if not near.any():  # before/after the ink: hold the nearest end's height
            j = np.argmin(np.abs(points[:, 0] - xi))
            ys[i] = points[j, 1]
        else:
            ys[i] = 0.5 * (points[near, 1].min() + points[near, 1].max())
    return ys
