"""LeRobot datasets both ways: store -> LeRobot -> store is bit-exact (PNG images), LeRobot's own
reader gives the policy's windows, foreign datasets import with --map, and malformed ones fail
in one line."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from lerobot_support import make_store, require

require("lerobot")

from lerobot.datasets import LeRobotDataset  # noqa: E402

from gelfusion.cli import main  # noqa: E402
from gelfusion.data import lerobot as bridge  # noqa: E402
from gelfusion.data.dataset import SequenceDataset  # noqa: E402
from gelfusion.data.episodes import EpisodeStore  # noqa: E402
from gelfusion.errors import ConfigError, DatasetError  # noqa: E402
from gelfusion.schema import ACTION, CAMERA, EEF_POS, GEL_LEFT, TIMESTAMP  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(store, its LeRobot export) shared by the read-only tests."""
    tmp = tmp_path_factory.mktemp("lerobot")
    store = make_store(tmp / "src.zarr")
    out = tmp / "ds"
    bridge.export_store(store, out, repo_id="test/wipe")
    return store, out


def test_store_to_lerobot_to_store_is_bit_exact(exported, tmp_path):
    store, out = exported
    back = tmp_path / "back.zarr"
    assert main(["import", str(out), "--from", "lerobot", "--out", str(back)]) == 0
    with EpisodeStore(store) as a, EpisodeStore(back) as b:
        assert b.keys == a.keys
        np.testing.assert_array_equal(b.episode_ends, a.episode_ends)
        for key in a.keys:
            x, y = a.read(key), b.read(key)
            assert y.dtype == x.dtype, key
            assert np.array_equal(x, y), key  # images, actions, poses, timestamps: same bits
        for i in range(a.n_episodes):
            assert b.episode_meta(i) == a.episode_meta(i)


def test_export_follows_lerobot_conventions(exported):
    _, out = exported
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"].startswith("v3")
    assert info["fps"] == 10  # the store's 0.1 s timestamps
    assert info["robot_type"] == "gelfusion_sim_gripper"
    f = info["features"]
    assert f["observation.images.wrist"]["dtype"] == "image"  # PNG: lossless
    assert tuple(f["observation.images.wrist"]["shape"]) == (40, 48, 3)
    assert tuple(f["observation.images.gel_left"]["shape"]) == (32, 32, 3)
    assert f["observation.state"]["names"][:3] == ["eef_pos_x", "eef_pos_y", "eef_pos_z"]
    assert len(f["observation.state"]["names"]) == 7 and len(f["action"]["names"]) == 10
    for key, ft in f.items():  # a name for every dimension
        if ft["dtype"] not in ("image", "video") and key not in (
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
        ):
            assert len(ft["names"]) == ft["shape"][0], key
    assert "gelfusion.robot0_demo_start_pose" in f and "gelfusion.timestamp" in f
    assert info["total_episodes"] == 3 and info["total_frames"] == 27
    ds = LeRobotDataset("test/wipe", root=out)
    assert list(ds.meta.tasks.index) == ["wipe"]
    assert (out / "meta" / "stats.json").is_file()


def test_lerobot_reader_gives_two_obs_steps_and_a_16_step_chunk(exported):
    store, out = exported
    dt = 0.1
    ds = LeRobotDataset(
        "test/wipe",
        root=out,
        delta_timestamps={
            "observation.images.wrist": [-dt, 0.0],
            "observation.images.gel_left": [-dt, 0.0],
            "observation.state": [-dt, 0.0],
            "action": [i * dt for i in range(16)],
        },
    )
    assert len(ds) == 27 and ds.num_episodes == 3
    i = 9  # frame 2 of episode 1 (frames 7..17)
    s = ds[i]
    assert s["observation.images.wrist"].shape == (2, 3, 40, 48)
    assert s["observation.images.gel_left"].shape == (2, 3, 32, 32)
    assert s["observation.state"].shape == (2, 7)
    assert s["action"].shape == (16, 10)
    with EpisodeStore(store) as st:
        cam, act, pos = st.read(CAMERA), st.read(ACTION), st.read(EEF_POS)
    idx = np.minimum(np.arange(i, i + 16), 17)  # clamped at the episode's last frame
    np.testing.assert_array_equal(s["action"].numpy(), act[idx])
    assert s["action_is_pad"].numpy().tolist() == (np.arange(i, i + 16) > 17).tolist()
    np.testing.assert_array_equal(s["observation.state"][:, :3].numpy(), pos[[i - 1, i]])
    wrist = np.rint(s["observation.images.wrist"].numpy() * 255).astype(np.uint8)
    np.testing.assert_array_equal(wrist.transpose(0, 2, 3, 1), cam[[i - 1, i]])


IMAGE_32 = {"dtype": "image", "shape": (32, 32, 3), "names": ["height", "width", "channels"]}


def _foreign_dataset(root, episodes=(5, 8), state_dim=9):
    """A LeRobot dataset of the usual kind: another camera name, a longer state vector."""
    features = {
        "observation.images.top": dict(IMAGE_32),
        "observation.images.tactile_l": dict(IMAGE_32),
        "observation.images.tactile_r": dict(IMAGE_32),
        "observation.state": {
            "dtype": "float32",
            "shape": (state_dim,),
            "names": [f"s{i}" for i in range(state_dim)],
        },
        "action": {"dtype": "float32", "shape": (10,), "names": [f"a{i}" for i in range(10)]},
    }
    ds = LeRobotDataset.create("other/pick", fps=15, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(3)
    for e, n in enumerate(episodes):
        for _ in range(n):
            frame = {
                k: rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for k in list(features)[:3]
            }
            frame["observation.state"] = rng.normal(size=state_dim).astype(np.float32)
            frame["action"] = rng.normal(size=10).astype(np.float32)
            frame["task"] = f"pick the chip {e}"
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


MAPS = [
    "observation.images.top=camera0_rgb",
    "observation.images.tactile_l=gel_left_rgb",
    "observation.images.tactile_r=gel_right_rgb",
    "observation.state[0:3]=robot0_eef_pos",
    "observation.state[3:6]=robot0_eef_rot_axis_angle",
    "observation.state[8:9]=robot0_gripper_width",
]


def test_lerobot_to_store_to_lerobot_keeps_every_frame_and_episode(tmp_path, capsys):
    src = _foreign_dataset(tmp_path / "foreign")
    store = tmp_path / "store.zarr"
    args = ["import", str(src), "--from", "lerobot", "--out", str(store)]
    assert main(args + sum((["--map", m] for m in MAPS), [])) == 0
    assert "observation.state[8:9]" in capsys.readouterr().out
    again = tmp_path / "again"
    assert main(["export", str(store), "--to", "lerobot", "--out", str(again)]) == 0
    a = LeRobotDataset("other/pick", root=src)
    b = LeRobotDataset("local/store", root=again)
    assert (b.num_episodes, len(b), b.fps) == (a.num_episodes, len(a), a.fps) == (2, 13, 15)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert int(y["episode_index"]) == int(x["episode_index"]) and int(y["frame_index"]) == int(
            x["frame_index"]
        )
        assert y["task"] == x["task"]
        assert np.array_equal(y["observation.images.wrist"], x["observation.images.top"])
        assert np.array_equal(y["observation.images.gel_right"], x["observation.images.tactile_r"])
        assert np.array_equal(y["observation.state"][:6], x["observation.state"][:6])
        assert np.array_equal(y["observation.state"][6], x["observation.state"][8])
        assert np.array_equal(y["action"], x["action"])
    # What `gelfusion train` reads: the training dataset opens the imported store.
    sample = SequenceDataset(
        store, {CAMERA: (32, 32), GEL_LEFT: (32, 32), "gel_right_rgb": (32, 32)}
    )[3]
    assert sample["action"].shape == (16, 10) and sample["obs"][CAMERA].shape == (2, 3, 32, 32)
    with EpisodeStore(store) as st:
        assert st.episode_meta(1)["task"] == "pick the chip 1"
        assert st.episode_meta(0)["source"] == "lerobot:local/foreign"
        np.testing.assert_allclose(st.read(TIMESTAMP)[:5], np.arange(5) / 15, atol=1e-6)


def test_import_names_what_the_preset_lacks(tmp_path, capsys):
    src = _foreign_dataset(tmp_path / "foreign", episodes=(3,))
    capsys.readouterr()  # LeRobot's writer above prints progress bars
    rc = main(
        [
            "import",
            str(src),
            "--from",
            "lerobot",
            "--out",
            str(tmp_path / "s.zarr"),
            "--map",
            MAPS[0],
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "gelfusion preset needs gel_left_rgb" in err and "--map" in err
    assert not (tmp_path / "s.zarr").exists()
    with pytest.raises(DatasetError, match="4 values per frame, robot0_eef_pos needs 3"):
        bridge.import_lerobot(
            src, tmp_path / "t.zarr", maps=["observation.state[0:4]=robot0_eef_pos"]
        )
    with pytest.raises(ConfigError, match="LEROBOT_KEY=STORE_KEY"):
        bridge.import_lerobot(src, tmp_path / "t.zarr", maps=["observation.state"])


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda r: (r / "meta" / "info.json").unlink(), "meta/info.json is missing"),
        (lambda r: (r / "meta" / "info.json").write_text("{not json"), "not JSON"),
        (lambda r: _edit_info(r, codebase_version="v2.1"), "codebase_version v2.1"),
        (lambda r: _edit_info(r, fps=None), "field 'fps' is missing"),
        (lambda r: shutil.rmtree(r / "data"), "data/chunk-*/file-*.parquet is missing"),
        (lambda r: (r / "meta" / "tasks.parquet").unlink(), "meta/tasks.parquet is missing"),
        (lambda r: shutil.rmtree(r / "meta" / "episodes"), "meta/episodes/chunk-*"),
        (
            lambda r: _truncate(next((r / "data").glob("chunk-*/file-*.parquet"))),
            "LeRobot cannot read it",
        ),
        (lambda r: _edit_info(r, total_frames=99), "info.json says 3 episodes / 99 frames"),
        # LeRobot finds episodes lacking and would download them: offline, it fails at once.
        (lambda r: _edit_info(r, total_episodes=5), "LeRobot cannot read it"),
    ],
)
def test_malformed_datasets_fail_in_one_line(exported, tmp_path, capsys, damage, message):
    root = tmp_path / "ds"
    shutil.copytree(exported[1], root)
    damage(root)
    rc = main(["import", str(root), "--from", "lerobot", "--out", str(tmp_path / "s.zarr")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "s.zarr").exists()


def _edit_info(root, **fields):
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    for k, v in fields.items():
        if v is None:
            info.pop(k)
        else:
            info[k] = v
    path.write_text(json.dumps(info))


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_export_refuses_an_existing_folder_and_a_store_without_poses(exported, tmp_path, capsys):
    store, out = exported
    assert main(["export", str(store), "--to", "lerobot", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    from gelfusion.data.synthetic import synthetic_episode

    bare = EpisodeStore.create(tmp_path / "bare.zarr")
    ep = synthetic_episode(5, np.random.default_rng(0), (32, 32), None)
    bare.append_episode({k: v for k, v in ep.items() if k in (CAMERA, TIMESTAMP)})
    bare.close()
    assert (
        main(
            ["export", str(tmp_path / "bare.zarr"), "--to", "lerobot", "--out", str(tmp_path / "x")]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "observation.state needs robot0_eef_pos" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_video_export_is_lossy_but_keeps_frames(tmp_path):
    store = make_store(tmp_path / "v.zarr", lengths=(6, 5), camera=(32, 32), tactile=(32, 32))
    out = tmp_path / "vid"
    report = bridge.export_store(store, out, video=True)
    assert report.video
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.gel_left"]["dtype"] == "video"
    assert any((out / "videos" / "observation.images.gel_left").glob("chunk-*/file-*.mp4"))
    back = bridge.import_lerobot(out, tmp_path / "back.zarr")
    assert (back.episodes, back.frames) == (2, 11)
    with EpisodeStore(store) as a, EpisodeStore(tmp_path / "back.zarr") as b:
        x, y = a.read(GEL_LEFT), b.read(GEL_LEFT)
        assert x.shape == y.shape and not np.array_equal(x, y)  # AV1 is lossy
        assert np.array_equal(a.read(ACTION), b.read(ACTION))  # low-dim stays exact
