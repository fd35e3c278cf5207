"""`benchmarks/insertion_approach.py`'s carry to the hole: measured to the right place, only while
the peg is held and lifted, and a replayed scenario that is no episode of the store refused."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from gelfusion.data.episodes import EpisodeStore
from gelfusion.sim.tasks.insertion.scenarios import test_scenarios as insertion_test_scenarios

_PATH = Path(__file__).parents[1] / "benchmarks" / "insertion_approach.py"
_spec = importlib.util.spec_from_file_location("insertion_approach", _PATH)
approach = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(approach)


def trial(scenario, path_mm: list[list[float]]) -> dict:
    """A `gelfusion eval` per-trial record with a given TCP path (x, y, z, width in mm)."""
    return {
        "scenario": asdict(scenario),
        "tcp_path": path_mm,
        "success": False,
        "failure_mode": "timeout",
        "phase": "transport",
    }


def write_eval(tmp_path: Path, trials: list[dict]) -> Path:
    out = tmp_path / "eval"
    out.mkdir()
    results = {
        "task": "insertion",
        "trials": len(trials),
        "successes": 0,
        "phases_reached": {"transport": len(trials), "align": 0},
        "failure_modes": {"timeout": len(trials)},
        "per_trial": trials,
    }
    (out / "results.json").write_text(json.dumps(results))
    return out


def test_carry_is_measured_to_the_hole_only_while_the_peg_is_held_and_lifted(tmp_path):
    sc = insertion_test_scenarios()[0]
    hole = approach.hole_xy(trial(sc, [[0, 0, 300, 45]]))
    x, y = hole
    held = trial(
        sc,
        [
            [x + 40, y, 150, 18],  # held, lifted, 40 mm off
            [x + 3, y, 90, 18],  # held but below 100 mm: not a carry
            [x + 1, y, 150, 45],  # open above the hole: not carrying
            [x, y + 12, 140, 18],  # held, lifted, 12 mm off: the closest carry
        ],
    )
    never = trial(sc, [[x, y, 150, 45], [x, y, 72, 18]])  # closed only on the table
    row = approach.summary(write_eval(tmp_path, [held, never]))
    assert row["to_hole_ref"] == "hole centre"
    assert row["to_hole_trials"] == 1
    assert row["to_hole_mm"] == pytest.approx([12.0, 12.0, 12.0])


def test_demos_measure_to_the_demonstrations_release_and_refuse_a_foreign_scenario(tmp_path):
    sc = insertion_test_scenarios()[0]
    store = EpisodeStore.create(tmp_path / "demos.zarr")
    n = 5
    pos = np.zeros((n, 3), np.float32)
    pos[:, 0] = [0.10, 0.12, 0.14, 0.16, 0.18]
    width = np.array([0.045, 0.018, 0.018, 0.018, 0.045], np.float32)  # last held at frame 3
    store.append_episode(
        {"robot0_eef_pos": pos, "robot0_gripper_width": width[:, None]},
        {"task": "insertion", "seed": sc.seed},
    )
    store.close()
    goals = approach.demo_goals(tmp_path / "demos.zarr")
    np.testing.assert_allclose(goals[sc.seed], [160.0, 0.0], atol=1e-3)

    ok = trial(sc, [[165.0, 0.0, 150.0, 18.0]])
    row = approach.summary(write_eval(tmp_path, [ok]), goals)
    assert row["to_hole_ref"] == "demonstration"
    assert row["to_hole_mm"][0] == pytest.approx(5.0, abs=1e-3)

    other = insertion_test_scenarios()[1]
    (tmp_path / "eval" / "results.json").unlink()
    (tmp_path / "eval").rmdir()
    with pytest.raises(SystemExit, match=f"scenario seed {other.seed} is no episode"):
        approach.summary(write_eval(tmp_path, [trial(other, [[0, 0, 150, 18]])]), goals)


def test_a_missing_demos_store_is_one_line(tmp_path):
    with pytest.raises(SystemExit, match="--demos: .*nothing.zarr"):
        approach.demo_goals(tmp_path / "nothing.zarr")


def test_the_close_is_read_where_the_width_first_drops_and_trials_that_never_close_are_left_out(
    tmp_path,
):
    sc = insertion_test_scenarios()[0]
    px, py = np.asarray(sc.peg_xy) * 1000.0
    first = trial(
        sc,
        [
            [px + 2, py, 90, 45],  # open, 2 mm off: the closest approach, not the close
            [px + 12, py, 72, 19],  # first closed step: 12 mm off at 72 mm
            [px, py, 72, 18],  # closed on the axis later: not the first close
        ],
    )
    second = trial(sc, [[px, py + 4, 80, 45], [px, py + 6, 74, 18]])
    never = trial(sc, [[px, py, 72, 45]])
    row = approach.summary(write_eval(tmp_path, [first, second, never]))
    assert row["closed"] == 2
    assert row["close_mm"] == pytest.approx([9.0, 73.0])  # medians of (12, 6) mm and (72, 74) mm
    assert row["closest_mm"] == pytest.approx(0.0)
