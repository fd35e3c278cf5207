"""EpisodeStore: round trip, zip export, atomic append under a killed writer, validation errors."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from gelfusion.data.episodes import EpisodeMeta, EpisodeStore
from gelfusion.data.synthetic import make_synthetic_store, synthetic_episode
from gelfusion.errors import DatasetError
from gelfusion.schema import EEF_POS, GEL_LEFT, GRIPPER


def small_store(path: Path, n_episodes: int = 3) -> EpisodeStore:
    return make_synthetic_store(
        path, n_episodes, (6, 10), camera_size=(16, 16), tactile_size=(12, 12)
    )


def snapshot(path: Path) -> dict[str, np.ndarray]:
    """Every committed array of a store (data and meta), for before/after comparisons."""
    with EpisodeStore(path) as s:
        out = {f"data/{k}": s.read(k) for k in s.keys}
        out.update({f"meta/{k}": s.root["meta"][k][: s.n_episodes] for k in s.meta_keys})
        out["meta/episode_ends"] = s.episode_ends.copy()
    return out


def test_appended_episodes_read_back_with_their_meta(tmp_path):
    rng = np.random.default_rng(1)
    store = EpisodeStore.create(tmp_path / "s.zarr")
    eps = [synthetic_episode(n, rng, (16, 16), (12, 12)) for n in (5, 7)]
    store.append_episode(eps[0], EpisodeMeta(task="wipe", seed=3, success=False, source="sim"))
    store.append_episode(eps[1], {"task": "wipe", "seed": 4})
    again = EpisodeStore(tmp_path / "s.zarr")
    assert again.episode_ends.tolist() == [5, 12]
    np.testing.assert_array_equal(again.get_episode(1)[GEL_LEFT], eps[1][GEL_LEFT])
    np.testing.assert_array_equal(again.get_episode(0)[EEF_POS], eps[0][EEF_POS])
    assert again.episode_meta(0) == {"task": "wipe", "seed": 3, "success": False, "source": "sim"}
    assert again.episode_meta(1)["seed"] == 4
    assert again.array(GEL_LEFT).chunks == (1, 12, 12, 3)  # one frame per chunk


def test_float64_lowdim_is_stored_as_the_schema_float32(tmp_path):
    store = EpisodeStore.create(tmp_path / "s.zarr")
    ep = synthetic_episode(4, np.random.default_rng(0), (8, 8), None)
    ep[EEF_POS] = ep[EEF_POS].astype(np.float64)
    store.append_episode(ep)
    assert store.array(EEF_POS).dtype == np.float32


def test_episode_with_other_keys_than_the_store_is_rejected(tmp_path):
    store = small_store(tmp_path / "s.zarr", 1)
    ep = synthetic_episode(4, np.random.default_rng(0), (16, 16), None)
    with pytest.raises(DatasetError, match="differ from the store's"):
        store.append_episode(ep)
    assert store.n_episodes == 1


def test_zip_export_opens_read_only_with_the_same_content(tmp_path):
    small_store(tmp_path / "s.zarr").close()
    EpisodeStore(tmp_path / "s.zarr").export_zip(tmp_path / "replay_buffer.zip")
    before, after = snapshot(tmp_path / "s.zarr"), snapshot(tmp_path / "replay_buffer.zip")
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    with pytest.raises(DatasetError, match="read-only"):
        EpisodeStore(tmp_path / "replay_buffer.zip", mode="a")


def test_ctrl_c_during_append_rolls_back(tmp_path, monkeypatch):
    store = small_store(tmp_path / "s.zarr", 2)
    before = snapshot(tmp_path / "s.zarr")
    calls = []
    original = zarr.Array.__setitem__

    def interrupted(self, sel, value):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        original(self, sel, value)

    monkeypatch.setattr(zarr.Array, "__setitem__", interrupted)
    ep = synthetic_episode(5, np.random.default_rng(9), (16, 16), (12, 12))
    with pytest.raises(KeyboardInterrupt):
        store.append_episode(ep)
    monkeypatch.undo()
    after = snapshot(tmp_path / "s.zarr")
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert all(store.array(k).shape[0] == store.n_frames for k in store.keys)


def _hanging_writer(path: str, stop_after: int, flag: str) -> None:
    """Child process: append one episode, but hang after `stop_after` zarr resize/write calls."""
    store = EpisodeStore(path, mode="a")
    steps = [0]

    def hang_after(fn):
        def wrapped(*a, **k):
            out = fn(*a, **k)
            steps[0] += 1
            if steps[0] == stop_after:  # the parent SIGKILLs us here
                Path(flag).touch()
                time.sleep(120)
            return out

        return wrapped

    zarr.Array.resize = hang_after(zarr.Array.resize)
    zarr.Array.__setitem__ = hang_after(zarr.Array.__setitem__)
    store.append_episode(synthetic_episode(9, np.random.default_rng(5), (16, 16), (12, 12)))
    Path(flag).touch()


# An append is (resize, write) per array: 7 data arrays, 4 meta arrays, then episode_ends.
# Kill after: the first resize; all frames written; the commit's resize (not its write); commit.
KILL_POINTS = {"first_resize": 1, "frames_written": 14, "commit_resize": 23, "committed": 24}


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_killed_writer_leaves_the_store_as_before_or_with_the_whole_episode(tmp_path, point):
    path = tmp_path / "s.zarr"
    small_store(path, 2).close()
    before = snapshot(path)
    flag = tmp_path / "flag"
    # A forked writer process (zarr resets its IO thread after fork), killed with SIGKILL.
    proc = multiprocessing.get_context("fork").Process(
        target=_hanging_writer, args=(str(path), KILL_POINTS[point], str(flag))
    )
    proc.start()
    deadline = time.monotonic() + 60
    while not flag.exists():
        assert proc.is_alive(), "writer exited before reaching the kill point"
        assert time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    assert proc.exitcode == -signal.SIGKILL

    reader = EpisodeStore(path)  # readers trust meta/episode_ends, even before recovery
    committed = point == "committed"
    assert reader.n_episodes == (3 if committed else 2)
    EpisodeStore(path, mode="a").close()  # recovery cuts the uncommitted tail
    after = snapshot(path)
    with EpisodeStore(path) as s:
        lengths = {k: s.array(k).shape[0] for k in s.keys}
        assert set(lengths.values()) == {s.n_frames}, lengths
        assert s.problems() == []
    for k in before:
        if committed:
            np.testing.assert_array_equal(after[k][: len(before[k])], before[k])
        else:
            np.testing.assert_array_equal(after[k], before[k])
    assert after["meta/episode_ends"][-1] == before["meta/episode_ends"][-1] + 9 * committed


def test_missing_store_is_one_line_error(tmp_path):
    with pytest.raises(DatasetError, match=r"nowhere\.zarr: no such episode store"):
        EpisodeStore(tmp_path / "nowhere.zarr")


def test_truncated_array_is_reported_with_both_lengths(tmp_path):
    store = small_store(tmp_path / "wipe.zarr")
    n = store.n_frames
    store.array(GEL_LEFT).resize((n - 3, 12, 12, 3))
    with pytest.raises(DatasetError) as e:
        EpisodeStore(tmp_path / "wipe.zarr")
    assert str(e.value) == (
        f"wipe.zarr: data/gel_left_rgb has {n - 3} frames, meta/episode_ends says {n}"
    )


def test_wrong_dtype_is_reported(tmp_path):
    store = small_store(tmp_path / "wipe.zarr")
    values = store.read(GRIPPER)
    del store.root["data"][GRIPPER]
    store.root["data"].create_array(GRIPPER, data=(values * 1000).astype(np.int32))
    with pytest.raises(DatasetError, match=r"data/robot0_gripper_width is .* int32, expected"):
        EpisodeStore(tmp_path / "wipe.zarr")


def test_nan_in_lowdim_is_reported_with_frame_and_episode(tmp_path):
    store = small_store(tmp_path / "wipe.zarr")
    frame = int(store.episode_ends[0]) + 2  # third frame of episode 1
    store.array(EEF_POS)[frame, 1] = np.nan
    with pytest.raises(
        DatasetError, match=rf"data/robot0_eef_pos has NaN/inf at frame {frame} \(episode 1\)"
    ):
        EpisodeStore(tmp_path / "wipe.zarr")


def test_missing_required_key_is_reported(tmp_path):
    store = small_store(tmp_path / "wipe.zarr")
    del store.root["data"][GEL_LEFT]
    with pytest.raises(
        DatasetError, match=r"wipe\.zarr: data/gel_left_rgb is missing \(store has: "
    ):
        EpisodeStore(tmp_path / "wipe.zarr").validate(required=(GEL_LEFT,))


def test_every_validation_message_is_one_line(tmp_path):
    store = small_store(tmp_path / "wipe.zarr")
    store.array(EEF_POS)[0, 0] = np.inf
    store.array(GEL_LEFT).resize((2, 12, 12, 3))
    found = EpisodeStore(tmp_path / "wipe.zarr", validate=False).problems(required=("action",))
    assert len(found) == 3
    assert all("\n" not in p and p.startswith("wipe.zarr: ") for p in found)


def test_writer_killed_during_the_first_episode_leaves_an_empty_store(tmp_path):
    path, flag = tmp_path / "s.zarr", tmp_path / "flag"
    EpisodeStore.create(path).close()
    proc = multiprocessing.get_context("fork").Process(
        target=_hanging_writer, args=(str(path), 6, str(flag))
    )
    proc.start()
    deadline = time.monotonic() + 60
    while not flag.exists():
        assert proc.is_alive() and time.monotonic() < deadline
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    store = EpisodeStore(path, mode="a")
    assert store.n_episodes == 0 and store.keys == [] and store.meta_keys == []
    store.append_episode(synthetic_episode(4, np.random.default_rng(0), (16, 16), None))
    assert store.n_frames == 4


def test_unknown_episode_meta_is_rejected(tmp_path):
    store = EpisodeStore.create(tmp_path / "s.zarr")
    ep = synthetic_episode(4, np.random.default_rng(0), (16, 16), None)
    with pytest.raises(DatasetError, match=r"unknown episode meta \['operator'\]"):
        store.append_episode(ep, {"task": "wipe", "operator": "me"})
    assert store.n_episodes == 0


@pytest.mark.parametrize("kind", ["empty_dir", "not_a_zip", "group_without_meta"])
def test_something_that_is_not_an_episode_store_is_one_line_error(tmp_path, kind):
    path = tmp_path / ("x.zip" if kind == "not_a_zip" else "x.zarr")
    if kind == "not_a_zip":
        path.write_text("hello")
    elif kind == "empty_dir":
        path.mkdir()
    else:
        zarr.open_group(path, mode="w", zarr_format=2).require_group("data")
    with pytest.raises(DatasetError, match=r"^x\.(zip|zarr): ") as e:
        EpisodeStore(path)
    assert "\n" not in str(e.value)


def test_a_second_writer_is_refused_until_the_first_closes(tmp_path):
    first = small_store(tmp_path / "s.zarr", 1)
    with pytest.raises(DatasetError, match=r"s\.zarr: another writer has this store open"):
        EpisodeStore(tmp_path / "s.zarr", mode="a")
    assert EpisodeStore(tmp_path / "s.zarr").n_episodes == 1  # readers are never blocked
    first.close()
    EpisodeStore(tmp_path / "s.zarr", mode="a").close()
