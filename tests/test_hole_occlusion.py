"""`benchmarks/hole_occlusion.py`: rays from the wrist camera to the hole's opening see it from
high above, and find the carried peg in front of it once the expert holds the peg over it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from gelfusion.sim import make_env
from gelfusion.sim.tasks import insertion

_PATH = Path(__file__).parents[1] / "benchmarks" / "hole_occlusion.py"
_spec = importlib.util.spec_from_file_location("hole_occlusion", _PATH)
occlusion = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(occlusion)


def test_the_carried_peg_hides_the_opening_it_is_held_over():
    env = make_env("insertion")
    raw = env.unwrapped
    try:
        sc = insertion.train_scenarios(1, seed=0)[0]
        obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
        expert = insertion.Expert(seed=0)
        expert.reset(raw)
        points = occlusion.opening_points(np.asarray(info["target_hole"]))
        assert len(points) == 1 + 3 * occlusion.ANGLES
        np.testing.assert_allclose(points[0, :2], info["target_hole"])
        lower = []
        while expert.phase not in ("align", "insert"):
            obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
            assert not (terminated or truncated)
            if expert.phase == "lower":
                lower.append(occlusion.seen_by_camera(raw, points)[0].mean())
        seen, blockers = occlusion.seen_by_camera(raw, points)
    finally:
        env.close()
    assert max(lower) > 0.9  # coming down toward it, the opening comes into plain view
    assert seen.mean() < 0.6 and "peg" in blockers  # over it, the peg stands in front of it
    assert len(blockers) == (~seen).sum()
