"""Bad inputs, damaged stores, full disks and concurrent writers, driven through the real CLI: each
ends in one line on stderr with exit code 2 (or behaves correctly), and what was there before is
intact. Internal bugs keep their traceback and say they are bugs."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from test_hardware_properties import FakeCamera, RecordingRobot
from test_train import make_store, train_args

from gelfusion import cli
from gelfusion.cli import main
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import ConfigError, HardwareError
from gelfusion.schema import CAMERA, EEF_POS, GRIPPER

torch.set_num_threads(1)


def one_line(capsys, argv, rc=2, kind=None, *needles) -> str:
    """Run the CLI; assert its exit code and that stderr is exactly one line with the needles."""
    assert main([str(a) for a in argv]) == rc
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    if kind:
        assert err.startswith(kind), err
    for needle in needles:
        assert needle in err, err
    return err


def tree_digest(path: Path) -> str:
    """sha256 over every file name and content under path: 'nothing changed' in one value."""
    h = hashlib.sha256()
    for f in sorted(path.rglob("*")):
        h.update(str(f.relative_to(path)).encode())
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def clean_store(tmp_path_factory) -> Path:
    return make_store(tmp_path_factory.mktemp("bad") / "clean.zarr", n_episodes=3, length=8)


@pytest.fixture
def store(clean_store, tmp_path) -> Path:
    path = tmp_path / "store.zarr"
    shutil.copytree(clean_store, path)
    return path


# ----------------------------------------------------------------- environment errors, one line


@pytest.mark.parametrize(
    "argv",
    [
        ["collect", "--task", "wipe", "--out", "{out}"],
        ["record", "--rig", "sim", "--out", "{out}"],
        ["eval", "--task", "wipe", "--policy", "p", "--out", "{out}"],
        ["eval", "--task", "wipe", "--policy", "p", "--video", "{out}"],
        ["render", "--task", "wipe", "--out", "{out}"],
        ["sim-sensor", "--out", "{out}"],
        ["sensors", "--rig", "sim", "--out", "{out}"],
        ["deploy", "--policy", "p", "--rig", "sim", "--json", "{out}"],
    ],
    ids=lambda a: " ".join(a[:1] + [x for x in a if x.startswith("--")][-1:]),
)
def test_an_unwritable_output_is_refused_before_any_work_naming_the_path(tmp_path, capsys, argv):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "sub" / "out.mp4"
    err = one_line(capsys, [a.replace("{out}", str(out)) for a in argv], 2, "", str(blocker))
    assert "not a directory" in err and blocker.read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.parametrize(
    "code, words",
    [
        (errno.ENOSPC, "disk is full"),
        (errno.EACCES, "no permission"),
        (errno.EROFS, "read-only"),
    ],
)
def test_os_errors_of_any_command_are_one_line_with_path_and_hint(monkeypatch, capsys, code, words):
    def fails(args):
        raise OSError(code, os.strerror(code), "/data/out/report.json")

    monkeypatch.setattr("gelfusion.commands.inspect.run", fails)
    one_line(capsys, ["inspect", "x"], 2, "", "/data/out/report.json", words)


def test_a_full_disk_during_a_checkpoint_is_one_line_and_leaves_no_temporary(
    clean_store, tmp_path, capsys, monkeypatch
):
    from gelfusion.training import checkpoint

    real, calls = checkpoint.torch.save, []

    def full_disk_on_the_second_save(obj, f, *a, **k):  # the first checkpoint fits, then not
        calls.append(1)
        if len(calls) == 1:
            return real(obj, f, *a, **k)
        f.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), getattr(f, "name", None))

    monkeypatch.setattr(checkpoint.torch, "save", full_disk_on_the_second_save)
    run = tmp_path / "run"
    one_line(capsys, train_args(clean_store, run, "--steps", "4"), 2, "OSError:", "disk is full")
    assert len(calls) == 2
    root = run / "checkpoints"
    assert not [p for p in root.iterdir() if p.name.startswith(".tmp-")]
    monkeypatch.undo()
    state, meta = checkpoint.load_checkpoint(checkpoint.find_checkpoint(root, "latest"))
    assert meta["step"] < 4  # the last complete checkpoint is kept
    assert not (run / "policy").exists()


def test_two_writers_creating_one_store_is_one_line(tmp_path, monkeypatch):
    path = tmp_path / "new.zarr"
    build = EpisodeStore._build_empty
    other = []

    def race(target, compressor, attrs, overwrite):  # another process renames its store in first
        build(target, None, None, False)
        other.append(EpisodeStore(target, mode="a"))
        build(target, compressor, attrs, overwrite)

    monkeypatch.setattr(EpisodeStore, "_build_empty", staticmethod(race))
    with pytest.raises(Exception) as e:
        EpisodeStore.create(path)
    assert "another process created" in str(e.value) and len(str(e.value).splitlines()) == 1
    other[0].close()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".new.zarr")]


def test_zarr_refusing_an_existing_array_is_one_line(tmp_path, monkeypatch, capsys):
    def creates_twice(args):
        root = zarr.open_group(tmp_path / "s.zarr", mode="w", zarr_format=2)
        root.create_array("a", shape=(1,), dtype="i8")
        root.create_array("a", shape=(1,), dtype="i8")

    monkeypatch.setattr("gelfusion.commands.inspect.run", creates_twice)
    one_line(capsys, ["inspect", "x"], 2, "StoreError:", "another process")


def test_a_garbage_config_yaml_on_resume_is_one_line_and_the_run_is_untouched(
    clean_store, tmp_path, capsys
):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_bytes(np.random.default_rng(0).bytes(300))
    before = tree_digest(run)
    # One line naming the file (the config loader reads it as text and reports what it is not).
    one_line(
        capsys, ["train", "--out", run, "--resume", "--data", clean_store], 2, "", "config.yaml"
    )
    assert tree_digest(run) == before


@pytest.mark.parametrize("content", [b"", b"\x00\xff\xfe garbage \x9c" * 20, b"- a\n- list\n"])
def test_a_rig_file_that_is_empty_garbage_or_not_a_mapping_is_one_line(tmp_path, capsys, content):
    rig = tmp_path / "rig.yaml"
    rig.write_bytes(content)
    one_line(capsys, ["sensors", "--rig", rig, "--out", tmp_path / "o"], 2, "ConfigError:", "rig")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["bench", "--threads", "-1"], "--threads"),
        (["bench", "--device", "cuda:7"], "cuda:7"),
        (["bench", "--device", "potato"], "potato"),
    ],
)
def test_bench_arguments_are_checked_before_work(capsys, argv, words):
    one_line(capsys, argv, 2, "gelfusion bench: error", words)


def test_an_internal_bug_keeps_its_traceback_and_says_so(monkeypatch, capsys):
    def bug(args):
        return {}["missing"]

    monkeypatch.setattr("gelfusion.commands.inspect.run", bug)
    assert main(["inspect", "x"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "KeyError" in err and "bug in gelfusion" in err


# ----------------------------------------------------------------- damaged stores


def _random_bytes(path: Path) -> None:
    path.write_bytes(np.random.default_rng(1).bytes(max(64, path.stat().st_size)))


def _set_chunks_x(path: Path) -> None:
    meta = path / "data" / GRIPPER / ".zarray"
    d = json.loads(meta.read_text())
    d["chunks"] = "x"
    meta.write_text(json.dumps(d))


def _tear(path: Path) -> None:
    f = path / "data" / CAMERA / "5.0.0.0"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _negative_ends(path: Path) -> None:
    zarr.open_array(path / "meta" / "episode_ends", mode="r+")[:] = [-5, 16, 24]


DAMAGE = {
    "episode_ends random bytes": (
        lambda p: _random_bytes(p / "meta/episode_ends/0"),
        "meta/episode_ends",
    ),
    "low-dim chunk random bytes": (lambda p: _random_bytes(p / f"data/{EEF_POS}/0.0"), EEF_POS),
    "garbage .zarray": (lambda p: (p / f"data/{EEF_POS}/.zarray").write_text("{garbage"), EEF_POS),
    "chunks x": (_set_chunks_x, GRIPPER),
    "torn image chunk": (_tear, f"{CAMERA} chunk 5.0.0.0"),
    "deleted image chunk": (lambda p: (p / f"data/{CAMERA}/7.0.0.0").unlink(), "frame 7"),
    "negative episode end": (_negative_ends, "episode_ends[0]=-5"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_store_fails_check_and_train_in_one_line_naming_it(
    store, tmp_path, capsys, damage
):
    damage_fn, names = DAMAGE[damage]
    damage_fn(store)
    before = tree_digest(store)
    one_line(capsys, ["inspect", store, "--check"], 2, "DatasetError:", names)
    one_line(capsys, train_args(store, tmp_path / "run"), 2, "DatasetError:", names)
    assert tree_digest(store) == before
    assert not (tmp_path / "run").exists()  # refused before the run directory was made


def test_a_chunk_damaged_while_training_is_one_line_naming_key_and_frame(store):
    from gelfusion.data.dataset import SequenceDataset

    ds = SequenceDataset(store, {CAMERA: (32, 32)}, val_ratio=0.0, cache_bytes=0)  # per sample
    _random_bytes(store / f"data/{CAMERA}/3.0.0.0")
    with pytest.raises(Exception) as e:
        for i in range(len(ds)):
            ds[i]
    message = str(e.value)
    assert f"data/{CAMERA} frame 3" in message and len(message.splitlines()) == 1


def test_a_clean_store_passes_check(store, capsys):
    assert main(["inspect", str(store), "--check"]) == 0


# ----------------------------------------------------------------- half-written state


def test_recover_removes_partial_chunk_files_and_check_passes(store, capsys):
    partial = store / "data" / EEF_POS / "0.0.3f2a9c.partial"
    partial.write_bytes(b"half a chunk")
    assert main(["inspect", str(store), "--check"]) == 0  # never read by zarr: not torn
    capsys.readouterr()
    EpisodeStore(store, mode="a").close()
    assert not partial.exists()


def test_a_store_creation_that_fails_midway_leaves_nothing(tmp_path, monkeypatch):
    path = tmp_path / "new.zarr"
    real = zarr.Group.create_array

    def dies(self, name, **kw):
        if name == "episode_ends":
            raise KeyboardInterrupt
        return real(self, name, **kw)

    monkeypatch.setattr(zarr.Group, "create_array", dies)
    with pytest.raises(KeyboardInterrupt):
        EpisodeStore.create(path)
    monkeypatch.undo()
    assert not path.exists() and not list(tmp_path.iterdir())
    with EpisodeStore.create(path) as s:  # a later collect creates it normally
        assert s.n_episodes == 0


def _create_slowly(path: str) -> None:
    import gelfusion.data.episodes as episodes

    real = zarr.Group.create_array

    def slow(self, name, **kw):
        time.sleep(30)
        return real(self, name, **kw)

    zarr.Group.create_array = slow
    episodes.EpisodeStore.create(path)


def test_a_store_creation_killed_in_its_first_second_leaves_no_store(tmp_path):
    import multiprocessing

    path = tmp_path / "new.zarr"
    proc = multiprocessing.get_context("fork").Process(target=_create_slowly, args=(str(path),))
    proc.start()
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    assert not path.exists()
    with EpisodeStore.create(path) as s:
        assert s.n_episodes == 0


def test_a_second_train_on_one_run_directory_is_refused(clean_store, tmp_path, capsys):
    from gelfusion.training.setup import lock_run_dir

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"step": 1}\n')
    before = tree_digest(run)
    held = lock_run_dir(run)  # another training process has it
    try:
        argv = train_args(clean_store, run, "--resume", "--steps", "2")
        one_line(capsys, argv, 2, "TrainingError:", "another training process")
    finally:
        os.close(held)
    assert tree_digest(run) == before


def test_an_unknown_task_recipe_is_one_line_and_nothing_is_written(clean_store, tmp_path, capsys):
    run = tmp_path / "run"
    argv = train_args(clean_store, run, "--task", "peeling", "--steps", "2")
    one_line(capsys, argv, 2, "ConfigError:", "task='peeling'", "'chip_pick'")
    assert not run.exists()


def test_prune_keeps_the_temporary_of_a_live_writer(tmp_path):
    import subprocess
    import sys

    from gelfusion.training.checkpoint import save_checkpoint

    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        root = tmp_path / "checkpoints"
        root.mkdir()
        live = root / f".tmp-step_000003-{other.pid}"
        live.mkdir()
        save_checkpoint(root, {"x": torch.zeros(1)}, {"step": 1})
        assert live.is_dir()
    finally:
        other.kill()
        other.wait()
    save_checkpoint(root, {"x": torch.zeros(1)}, {"step": 2})
    assert not live.exists()  # its writer is gone: a leftover


# ----------------------------------------------------------------- values that mean nothing


@pytest.mark.parametrize("override", ["train.lr=inf", "train.lr=1e30", "train.seed=-1"])
def test_meaningless_training_values_are_refused_before_anything_runs(
    clean_store, tmp_path, capsys, override
):
    run = tmp_path / "run"
    field = override.split("=")[0].split(".")[1]
    one_line(capsys, train_args(clean_store, run, overrides=[override]), 2, "ConfigError:", field)
    assert not run.exists()


def test_a_diverging_loss_stops_training_without_exporting(
    clean_store, tmp_path, capsys, monkeypatch
):
    from gelfusion.models.policy import GelFusionPolicy

    real = GelFusionPolicy.compute_loss

    def nan_loss(self, batch):
        loss, info = real(self, batch)
        return loss * float("nan"), info

    monkeypatch.setattr(GelFusionPolicy, "compute_loss", nan_loss)
    run = tmp_path / "run"
    one_line(capsys, train_args(clean_store, run, "--steps", "3"), 2, "TrainingError:", "nan")
    assert not (run / "policy").exists()
    assert not (run / "checkpoints").exists()


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["collect", "--task", "wipe", "--seed", "-1", "--out", "{tmp}/s.zarr"], "--seed"),
        (["render", "--task", "wipe", "--seed", "-5", "--out", "{tmp}/v.mp4"], "--seed"),
        (["eval", "--task", "wipe", "--inference-steps", "-1"], "--inference-steps"),
        (["eval", "--task", "wipe", "--inference-steps", "0"], "--inference-steps"),
        (["deploy", "--policy", "p", "--rig", "sim", "--inference-steps", "0"], "--inference"),
        (["deploy", "--policy", "p", "--rig", "sim", "--seconds", "nan"], "--seconds"),
        (["ablate", "--task", "wipe", "--seeds", "0", "--out", "{tmp}/report"], "--seeds"),
        (["ablate", "--task", "wipe", "--trials", "0", "--work", "{tmp}/work"], "--trials"),
        (["demo", "--trials", "0", "--out", "{tmp}/demo"], "--trials"),
    ],
)
def test_meaningless_command_values_are_refused_before_any_work(tmp_path, capsys, argv, flag):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    one_line(capsys, argv, 2, "", flag)
    assert not list(tmp_path.iterdir())  # nothing collected, trained or written


def test_overwrite_never_deletes_folders_of_a_directory_that_holds_no_run(
    clean_store, tmp_path, capsys
):
    user = tmp_path / "mine"
    for name in ("tb", "policy", "checkpoints"):
        (user / name).mkdir(parents=True)
        (user / name / "keep.txt").write_text(name)
    (user / "metrics.jsonl").write_text("{}\n")
    before = tree_digest(user)
    one_line(capsys, train_args(clean_store, user, "--overwrite"), 2, "ConfigError:", "refusing")
    assert tree_digest(user) == before


# ----------------------------------------------------------------- safety values


@pytest.mark.parametrize(
    "field, value",
    [
        ("max_command_dt_s", "-1"),
        ("policy_timeout_s", ".nan"),
        ("max_linear_speed", ".inf"),
        ("sensor_timeout_s", "0"),
    ],
)
def test_a_rig_safety_limit_that_is_not_finite_and_positive_is_one_line(
    tmp_path, capsys, field, value
):
    import yaml

    from gelfusion.hardware.rig import RIGS_DIR

    data = yaml.safe_load((RIGS_DIR / "sim.yaml").read_text())
    data.setdefault("safety", {})[field] = yaml.safe_load(value)  # '.nan' -> nan, '.inf' -> inf
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(data))
    one_line(capsys, ["sensors", "--rig", rig, "--out", tmp_path / "o"], 2, "ConfigError:", field)
    assert not (tmp_path / "o").exists()


def test_the_filter_never_extrapolates_past_the_box():
    from gelfusion.hardware.robot import PoseCommand
    from gelfusion.hardware.safety import SafetyFilter, SafetyLimits, SafetyReport

    limits = SafetyLimits(workspace_max=(0.35, 0.5, 0.6))
    last = PoseCommand(np.array([0.35, 0.0, 0.3]), np.zeros(3), 0.04)
    out = SafetyFilter(limits).apply(
        PoseCommand(np.array([0.0, 0.0, 0.3]), np.zeros(3), 0.04), last, 5.0, SafetyReport()
    )
    assert limits.contains(out.pos) and out.pos[0] >= 0.35 - limits.max_linear_speed * 0.1 - 1e-9


# ----------------------------------------------------------------- runner warm-up


def _run_warm_up(policy, robot):
    """Run a policy behind a live fake camera; returns the exception the runner raised."""
    from gelfusion.hardware.runner import Runner, RunnerConfig
    from gelfusion.hardware.safety import SafeRobot, SafetyLimits
    from gelfusion.hardware.sync import PoseBuffer, Synchronizer

    with FakeCamera(CAMERA) as cam:
        sync = Synchronizer({CAMERA: cam.buffer}, PoseBuffer())
        config = RunnerConfig(image_sizes={CAMERA: (24, 24)}, warmup_timeout_s=0.5)
        runner = Runner(policy, SafeRobot(robot, SafetyLimits()), sync, config)
        with pytest.raises(Exception) as e:
            runner.run(1.0)
    return e.value


def test_a_policy_hanging_in_warm_up_times_out_with_the_robot_stopped():
    release = threading.Event()

    class Hangs:
        def predict_action(self, obs):
            release.wait(10.0)

    robot, t0 = RecordingRobot(), time.monotonic()
    try:
        error = _run_warm_up(Hangs(), robot)
    finally:
        release.set()
    assert isinstance(error, HardwareError) and "warm-up" in str(error)
    assert time.monotonic() - t0 < 3.0 and robot.stopped.is_set() and not robot.commands


def test_a_policy_raising_in_warm_up_stops_the_robot():
    class Raises:
        def predict_action(self, obs):
            raise ConfigError("bad observation")

    robot = RecordingRobot()
    assert isinstance(_run_warm_up(Raises(), robot), ConfigError)
    assert robot.stopped.is_set() and not robot.commands


def test_cli_maps_multi_line_worker_errors_to_their_last_line():
    text = (
        "Caught DatasetError in DataLoader worker process 0.\nOriginal Traceback (most recent "
        "call last):\n  File x\ngelfusion.errors.DatasetError: s.zarr: data/k frame 3 bad"
    )
    assert cli._one_line(text) == "s.zarr: data/k frame 3 bad"
