"""`benchmarks/hole_probe.py`: the wrist encoder trained on the frames near the hole alone."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from gelfusion import schema
from gelfusion.collect import collect, store_scenarios
from gelfusion.data.episodes import EpisodeStore
from gelfusion.sim.tasks.insertion.judge import InsertionProgress

_DIR = Path(__file__).parents[1] / "benchmarks"
sys.path.insert(0, str(_DIR))
_spec = importlib.util.spec_from_file_location("hole_probe", _DIR / "hole_probe.py")
hole_probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hole_probe)


@pytest.fixture(scope="module")
def missed_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("probe") / "s.zarr"
    collect("insertion", out, episodes=2, progress=False, hole_miss=0.03)
    return out


def test_the_near_frames_are_those_within_the_radius_with_the_hole_offset(missed_store):
    store = EpisodeStore(missed_store)
    frames, offsets, episode = hole_probe.near_frames(store, 40.0)
    want = []
    for i, sc in enumerate(store_scenarios(store, task="insertion")):
        ep = store.get_episode(i, [schema.EEF_POS])
        off = np.asarray(InsertionProgress.start(sc).target) - ep[schema.EEF_POS][:, :2]
        want.append(off[np.linalg.norm(off, axis=1) < 0.04])
    np.testing.assert_allclose(offsets, np.concatenate(want), atol=1e-6)
    assert frames.shape[0] == len(offsets) == len(episode) and set(episode) == {0, 1}
    # the carry ended beside the hole: frames at 1-4 cm, not only the ones over it
    assert (np.linalg.norm(offsets, axis=1) > 0.01).sum() >= 5


def test_the_probe_trains_and_tables_by_distance(missed_store, capsys):
    argv = ["--data", str(missed_store), "--epochs", "1", "--val-ratio", "0.5"]
    assert hole_probe.main(argv) == 0
    out = capsys.readouterr().out
    assert "| 1 |" in out and "| 0-5 |" in out and "error / distance" in out
    for bad, said in (
        (["--radius", "0"], "--radius=0.0"),
        (["--radius", "0.001"], "both need some"),
    ):
        with pytest.raises(SystemExit) as err:
            hole_probe.main([*argv, *bad])
        assert said in str(err.value) and "\n" not in str(err.value)
