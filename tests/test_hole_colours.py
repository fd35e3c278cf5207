"""Each hole's cell in its own colour (`scene.build(spec, colours=True)`,
`benchmarks/hole_colours.py`): only the colour changes (the same geoms, contacts and GelSight
images), the wrist camera sees the target's colour where the box is in view, and the benchmark
keeps its simulation in the process that has the colours."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from gelfusion.sim import make_env
from gelfusion.sim.tasks import insertion
from gelfusion.sim.tasks.insertion import scene

_PATH = Path(__file__).parents[1] / "benchmarks" / "hole_colours.py"
_spec = importlib.util.spec_from_file_location("hole_colours", _PATH)
hole_colours = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hole_colours)


def test_every_plate_box_belongs_to_the_cell_it_lies_in():
    cells = {name: np.asarray(v[0]) for name, v in scene.HOLES.items()}
    cells[None] = np.asarray(scene.SOLID_CELL)
    boxes = scene.puzzle_box_cells()
    assert {b[0] for b in boxes} == set(cells)
    for hole, c, _, _ in boxes:
        assert np.all(np.abs(c - cells[hole]) <= scene.CELL_HALF + 1e-9), (hole, c)
    plain = scene.puzzle_box_geoms()
    assert len(plain) == len(boxes)
    for (_, c, h, y), (c0, h0, y0) in zip(boxes, plain):
        assert np.array_equal(c, c0) and np.array_equal(h, h0) and y == y0


@pytest.fixture(scope="module")
def scenes():
    """One scenario's first observation and the compiled model, plain and coloured, with the
    box turned a quarter so the round cell is not where it lies at yaw 0."""
    sc = insertion.Scenario(
        seed=1, category="fixed", peg_xy=(0.15, 0.0), box_xy=(-0.10, 0.0), box_yaw=np.pi / 2
    )
    out = {}
    for colours in (False, True):
        hole_colours.scene.build = hole_colours.coloured if colours else hole_colours._plain_build
        env = make_env("insertion")
        try:
            obs, _ = env.reset(seed=1, options={"scenario": sc})
            out[colours] = (obs, env.unwrapped.model)
        finally:
            env.close()
            hole_colours.scene.build = hole_colours._plain_build
    return out


def test_only_the_colour_changes_and_the_wrist_camera_sees_the_target_cell(scenes):
    (plain, plain_model), (painted, model) = scenes[False], scenes[True]
    assert model.ngeom == plain_model.ngeom
    for field in ("geom_contype", "geom_conaffinity", "geom_size", "geom_friction", "geom_pos"):
        np.testing.assert_array_equal(getattr(model, field), getattr(plain_model, field))
    changed = np.flatnonzero(np.any(model.geom_rgba != plain_model.geom_rgba, axis=1))
    names = [model.geom(int(i)).name for i in changed]
    assert names and all(n.startswith("puzzle_box_top") for n in names)
    assert len(names) == len(scene.puzzle_box_cells()) - 1  # every cell but the solid one
    for key in ("gel_left_rgb", "gel_right_rgb"):
        np.testing.assert_array_equal(plain[key], painted[key])
    img = painted["camera0_rgb"].astype(int)
    red = (img[..., 0] > 140) & (img[..., 1] < 90) & (img[..., 2] < 90)
    green = (img[..., 1] > 140) & (img[..., 0] < 100) & (img[..., 2] < 100)
    assert red.sum() >= 4 and green.sum() >= 4, "the coloured cells are not in the wrist frame"
    plain_img = plain["camera0_rgb"].astype(int)
    assert not ((plain_img[..., 0] > 140) & (plain_img[..., 1] < 90)).any()


def test_the_benchmark_runs_its_simulation_on_one_worker():
    def one_worker(argv):
        return hole_colours.one_worker(argv, hole_colours.INSTALLED)

    assert one_worker(["eval", "--policy", "p"]) == [
        "eval",
        "--policy",
        "p",
        "--workers",
        "1",
    ]
    assert one_worker(["train", "--data", "d"]) == ["train", "--data", "d"]
    assert one_worker(["collect", "--workers", "1"]) == ["collect", "--workers", "1"]
    with pytest.raises(SystemExit, match="--workers '2': the colours are installed.*expected --"):
        one_worker(["collect", "--workers", "2"])


def _wrist_tilt():
    path = Path(__file__).parents[1] / "benchmarks" / "wrist_tilt.py"
    spec = importlib.util.spec_from_file_location("wrist_tilt", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_wrist_tilt_benchmark_refuses_what_it_cannot_run(monkeypatch):
    """`wrist_tilt.py`: a tilt that is not degrees in (-90, 90), no command, or other workers are
    refused in one line before anything runs; a forwarded command runs at the tilt."""
    wrist_tilt = _wrist_tilt()
    monkeypatch.setattr(insertion.InsertionEnv, "wrist_tilt_deg", None)
    for argv, message in (
        (["--tilt", "x", "collect"], "--tilt 'x': expected degrees"),
        (["--tilt", "95", "collect"], "--tilt 95: expected degrees in"),
        (["--tilt", "-20"], "usage: wrist_tilt.py"),
        (["collect", "--tilt", "-20"], "usage: wrist_tilt.py"),
        (["--tilt", "-20", "collect", "--workers", "2"], "the wrist tilt of -20 degrees is set"),
    ):
        with pytest.raises(SystemExit, match=message):
            wrist_tilt.main(argv)
        assert insertion.InsertionEnv.wrist_tilt_deg is None, argv
    seen = {}

    def fake_cli(argv):
        seen["argv"], seen["tilt"] = argv, insertion.InsertionEnv.wrist_tilt_deg
        return 0

    import gelfusion.cli

    monkeypatch.setattr(gelfusion.cli, "main", fake_cli)
    assert wrist_tilt.main(["--tilt", "-20", "eval", "--policy", "p"]) == 0
    assert seen == {"argv": ["eval", "--policy", "p", "--workers", "1"], "tilt": -20.0}
    assert insertion.InsertionEnv.wrist_tilt_deg is None  # the task's own mount again
