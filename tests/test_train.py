"""The Trainer's behaviour: a run directory that holds everything, EMA schedule, atomic checkpoints,
a resumable data order, and one clear line for every bad input. (Kill/resume and DDP runs are in
test_train_resume.py and test_train_ddp.py; they reuse the helpers below.)"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gelfusion.cli import main as cli_main
from gelfusion.errors import ConfigError
from gelfusion.training.checkpoint import (
    find_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from gelfusion.training.ema import EMA, ema_decay
from gelfusion.training.order import EpochBatches, SeededSamples

# The small preset's structure at a size that trains in well under a second per step.
TINY = [
    "policy.camera_shape=[32,32]",
    "policy.tactile_shape=[32,32]",
    "policy.vision.patch_size=16",
    "policy.vision.embed_dim=16",
    "policy.vision.depth=1",
    "policy.vision.num_heads=2",
    "policy.tactile.resnet_width=8",
    "policy.tactile.pool_head_dim=16",
    "policy.unet.down_dims=[8,16]",
    "policy.unet.step_embed_dim=8",
    "train.warmup_steps=2",
    "train.log_every_steps=1",
    "data.val_ratio=0.25",
    "data.cache_images=true",
]


def make_store(path: Path, n_episodes: int = 4, length: int = 10, tactile: bool = True) -> Path:
    """A tiny synthetic EpisodeStore (32 px images) built with the data engineer's EpisodeStore."""
    from gelfusion.data.synthetic import make_synthetic_store

    make_synthetic_store(
        path,
        n_episodes=n_episodes,
        episode_length=length,
        camera_size=(32, 32),
        tactile_size=(32, 32) if tactile else None,
        seed=1,
    ).close()
    return path


def train_args(store: Path, out: Path, *flags: str, overrides=(), preset="gelfusion") -> list[str]:
    """CLI arguments: flags first, then the field=value overrides (argparse wants them last)."""
    return [
        "train",
        "--preset",
        preset,
        "--size",
        "small",
        "--data",
        str(store),
        "--out",
        str(out),
        "--batch-size",
        "6",
        "--no-progress",
        *flags,
        *TINY,
        *overrides,
    ]


def run_subprocess(args: list[str], launcher=None) -> subprocess.Popen:
    """`python -m gelfusion ...` (or `launcher ...`) with one thread per process: reproducible."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    launcher = launcher or [sys.executable, "-m", "gelfusion"]
    return subprocess.Popen(
        [*launcher, *args], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def final_state(run: Path) -> dict:
    state, _ = load_checkpoint(find_checkpoint(run / "checkpoints", "latest"))
    return state


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return make_store(tmp_path_factory.mktemp("data") / "tiny.zarr")


@pytest.fixture(scope="module")
def trained_run(store, tmp_path_factory) -> Path:
    """One short in-process training run (2 epochs of 3 steps) shared by the output tests."""
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("runs") / "run"
    assert cli_main(train_args(store, run, "--epochs", "2")) == 0
    return run


# ----------------------------------------------------------------------------- the run directory
def test_run_writes_config_checkpoints_logs_and_policy(trained_run):
    for name in ("config.yaml", "metrics.jsonl", "checkpoints/latest/state.pt", "policy"):
        assert (trained_run / name).exists(), name
    assert (trained_run / "checkpoints/best").is_symlink()
    assert list((trained_run / "tb").rglob("events.out.tfevents.*"))


def test_validation_loss_each_epoch_and_attention_weights_logged(trained_run):
    lines = [json.loads(x) for x in (trained_run / "metrics.jsonl").read_text().splitlines()]
    val = [x for x in lines if "val/loss" in x]
    assert [x["epoch"] for x in val] == [1, 2]
    assert all(np.isfinite(x["val/loss"]) for x in val)
    last = val[-1]
    weights = [last[f"val/attention_{k}"] for k in ("W_V", "W_T_left", "W_T_right")]
    assert min(weights) >= 0 and sum(weights) == pytest.approx(1.0, abs=1e-2)
    assert any("train/samples_per_s" in x and "train/lr" in x for x in lines)


def test_exported_policy_is_the_ema_and_loads_with_one_call(trained_run):
    from gelfusion.models.policy import GelFusionPolicy

    policy = GelFusionPolicy.from_pretrained(trained_run / "policy")
    ema = final_state(trained_run)["ema"]["model"]
    for name, value in policy.state_dict().items():
        assert torch.equal(value, ema[name]), name
    live = final_state(trained_run)["policy"]
    assert any(not torch.equal(v, live[k]) for k, v in ema.items() if v.is_floating_point())


def test_existing_run_dir_is_refused_without_resume_or_overwrite(store, trained_run, capsys):
    assert cli_main(train_args(store, trained_run, "--epochs", "2")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ConfigError:") and "--resume" in err and len(err.splitlines()) == 1


def test_overwrite_refuses_a_directory_that_is_not_a_run(store, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("precious")
    _one_line_error(capsys, train_args(store, tmp_path, "--overwrite"), "ConfigError", "refusing")
    assert (tmp_path / "notes.txt").read_text() == "precious"


def test_resume_with_a_different_config_is_refused(store, trained_run, capsys):
    assert (
        cli_main(
            train_args(store, trained_run, "--epochs", "2", "--resume", overrides=["train.lr=1e-3"])
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.startswith("ConfigError:") and "train.lr" in err


def test_a_field_added_since_the_run_started_resumes_at_its_default(tmp_path):
    """A checkpoint's config written before a field existed lacks it: the field counts as its
    default, and a real difference is still refused."""
    from gelfusion.config import load_preset, to_dict
    from gelfusion.errors import CheckpointError
    from gelfusion.training.setup import check_resume_config

    current = to_dict(load_preset("gelfusion", "small", list(TINY)))
    saved = {k: dict(v) if isinstance(v, dict) else v for k, v in current.items()}
    del saved["data"]["feature_views"]  # a run started before data.feature_views
    check_resume_config(saved, current, tmp_path / "ckpt")
    changed = {**current, "data": {**current["data"], "feature_views": 2}}
    with pytest.raises(CheckpointError, match="data.feature_views=1, this command gives"):
        check_resume_config(saved, changed, tmp_path / "ckpt")


def test_resuming_a_finished_run_changes_no_weight(store, trained_run):
    before = final_state(trained_run)
    args = train_args(
        store, trained_run, "--epochs", "2", "--resume", overrides=["train.log_every_steps=3"]
    )
    assert cli_main(args) == 0  # logging cadence may change on resume; the numbers may not
    after = final_state(trained_run)
    assert all(torch.equal(before["policy"][k], after["policy"][k]) for k in before["policy"])


# ----------------------------------------------------------------------------- EMA
def test_ema_decay_follows_diffusion_policy_schedule():
    assert ema_decay(0) == 0.0
    assert ema_decay(1) == pytest.approx(1 - 2**-0.75)
    assert ema_decay(10_000) == pytest.approx(1 - 10_001**-0.75)
    assert ema_decay(10**9) == 0.9999  # clipped at max_decay


def test_ema_update_blends_parameters_and_copies_buffers():
    model = torch.nn.BatchNorm1d(3)
    ema = EMA(model)
    ema.update(model)  # decay 0: follows exactly
    with torch.no_grad():
        model.weight.fill_(2.0)
        model.running_mean.fill_(5.0)
    decay = ema.update(model)
    assert torch.allclose(ema.model.weight, torch.full((3,), decay * 1.0 + (1 - decay) * 2.0))
    assert torch.equal(ema.model.running_mean, model.running_mean)


# ----------------------------------------------------------------------------- data order
def test_data_order_resumed_mid_epoch_replays_the_rest_exactly():
    full = list(EpochBatches(50, 8, seed=3))
    sampler = EpochBatches(50, 8, seed=3)
    sampler.set_epoch(0, start_batch=4)
    assert list(sampler) == full[4:]
    sampler.set_epoch(1)
    assert list(sampler) != full  # a new permutation each epoch


def test_data_order_shards_one_global_batch_across_processes():
    one = list(EpochBatches(50, 8, seed=3))
    ranks = [list(EpochBatches(50, 8, rank=r, world_size=2, seed=3)) for r in range(2)]
    for step, batch in enumerate(one):
        assert ranks[0][step] + ranks[1][step] == batch
    assert len(one) == 50 // 8  # the incomplete last batch is dropped


def test_weighted_data_order_draws_in_proportion_and_resumes_exactly():
    weights = torch.cat([torch.zeros(25), torch.ones(20), torch.full((5,), 4.0)])
    full = list(EpochBatches(50, 8, seed=3, weights=weights))
    drawn = np.array([i for batch in full for i, _ in batch])
    assert len(full) == 50 // 8 and drawn.min() >= 25  # weight 0: never drawn
    assert 0.3 < np.mean(drawn >= 45) < 0.7  # 5 windows at 4x hold half the weight
    seeds = [s for batch in full for _, s in batch]
    assert len(set(seeds)) == len(seeds)  # a window drawn twice gets a seed per draw
    sampler = EpochBatches(50, 8, seed=3, weights=weights)
    sampler.set_epoch(0, start_batch=2)
    assert list(sampler) == full[2:]
    ranks = [
        list(EpochBatches(50, 8, rank=r, world_size=2, seed=3, weights=weights)) for r in (0, 1)
    ]
    assert all(ranks[0][k] + ranks[1][k] == full[k] for k in range(len(full)))
    with pytest.raises(ValueError, match="non-negative"):
        EpochBatches(50, 8, weights=-weights)


def relabel_sources(store: Path, sources: dict[int, str]) -> Path:
    """Give episodes of a synthetic store other meta sources (take-overs: dagger:<gate>:<slot>)."""
    import zarr

    arr = zarr.open_group(store, mode="r+")["meta/source"]
    for i, source in sources.items():
        arr[i] = source
    return store


def test_take_over_share_draws_that_share_from_the_named_gates(tmp_path):
    from gelfusion.data.dataset import SequenceDataset
    from gelfusion.training.order import take_over_weights

    path = make_store(tmp_path / "dagger.zarr", n_episodes=4, length=10)
    relabel_sources(path, {2: "dagger:grasp:0", 3: "dagger:rim:5"})
    ds = SequenceDataset(path, {"camera0_rgb": (32, 32)}, val_ratio=0.0, cache_bytes=0)
    sources = ds.window_sources()
    assert list(sources[::10]) == ["synthetic", "synthetic", "dagger:grasp:0", "dagger:rim:5"]
    assert take_over_weights(ds, 0.0) is None
    every = take_over_weights(ds, 0.8).numpy()
    assert every[20:].sum() == pytest.approx(0.8) and every[:20].sum() == pytest.approx(0.2)
    rim = take_over_weights(ds, 0.5, "rim").numpy()  # the grasp take-over counts as a demonstration
    assert rim[30:].sum() == pytest.approx(0.5) and np.allclose(rim[:30], 0.5 / 30)
    with pytest.raises(ConfigError, match="no take-over windows of the gates 'hole'"):
        take_over_weights(ds, 0.5, "hole")


def test_take_over_share_trains_and_refuses_a_store_without_take_overs(tmp_path, capsys):
    path = relabel_sources(make_store(tmp_path / "dagger.zarr"), {3: "dagger:rim:1"})
    share = ["data.take_over_share=0.5", "data.take_over_gates=rim"]
    assert cli_main(train_args(path, tmp_path / "run", "--epochs", "1", overrides=share)) == 0
    _, meta = load_checkpoint(find_checkpoint(tmp_path / "run" / "checkpoints", "latest"))
    assert meta["step"] > 0 and (tmp_path / "run" / "policy").is_dir()
    plain = make_store(tmp_path / "plain.zarr")
    args = train_args(plain, tmp_path / "run2", overrides=share)
    _one_line_error(capsys, args, "ConfigError", "take_over_share", "plain.zarr")
    args = train_args(plain, tmp_path / "run3", overrides=["data.take_over_gates=rim"])
    _one_line_error(capsys, args, "ConfigError", "take_over_gates")


def test_seeded_samples_augment_from_the_sample_seed_and_restore_global_rng():
    class Noisy(torch.utils.data.Dataset):
        def __getitem__(self, i):
            return torch.rand(2), np.random.rand(), random.random()

        def __len__(self):
            return 4

    ds = SeededSamples(Noisy())
    torch.manual_seed(0)
    before = torch.get_rng_state()
    a, b = ds[(1, 77)], ds[(1, 77)]
    assert torch.equal(a[0], b[0]) and a[1:] == b[1:]
    assert not torch.equal(ds[(1, 78)][0], a[0])
    assert torch.equal(torch.get_rng_state(), before)


# ----------------------------------------------------------------------------- checkpoints
def test_checkpoint_swap_keeps_latest_and_best_and_prunes_the_rest(tmp_path):
    root = tmp_path / "checkpoints"
    save_checkpoint(root, {"x": torch.zeros(1)}, {"step": 1}, links=("latest", "best"))
    save_checkpoint(root, {"x": torch.ones(1)}, {"step": 2})
    save_checkpoint(root, {"x": torch.ones(1) * 3}, {"step": 3})
    assert sorted(p.name for p in root.iterdir()) == [
        "best",
        "latest",
        "step_000001",
        "step_000003",
    ]
    state, meta = load_checkpoint(find_checkpoint(root))
    assert meta["step"] == 3 and state["x"].item() == 3


def test_corrupt_checkpoint_is_a_one_line_error(tmp_path):
    from gelfusion.errors import CheckpointError

    root = tmp_path / "checkpoints"
    path = save_checkpoint(root, {"x": torch.zeros(1000)}, {"step": 1})
    data = (path / "state.pt").read_bytes()
    (path / "state.pt").write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(CheckpointError, match="sha256") as info:
        load_checkpoint(find_checkpoint(root))
    assert "\n" not in str(info.value)


def test_resume_from_a_corrupt_checkpoint_fails_instead_of_starting_over(
    store, trained_run, capsys
):
    import shutil

    run = trained_run.parent / "corrupt"
    shutil.copytree(trained_run, run, symlinks=True)
    (run / "checkpoints/latest/meta.json").write_text("{not json")
    assert cli_main(train_args(store, run, "--epochs", "2", "--resume")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("CheckpointError:") and "meta.json" in err


# ----------------------------------------------------------------------------- bad input
def _one_line_error(capsys, args: list[str], kind: str, *words: str) -> None:
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"{kind}:"), err
    for w in words:
        assert w in err, err


def test_missing_store_is_one_line(tmp_path, capsys):
    _one_line_error(
        capsys, train_args(tmp_path / "nope.zarr", tmp_path / "run"), "DatasetError", "nope.zarr"
    )
    assert not (tmp_path / "run").exists()  # nothing written before the inputs are checked


def test_preset_needing_gel_images_on_a_vision_store_is_one_line(tmp_path, capsys):
    vision = make_store(tmp_path / "vision.zarr", n_episodes=2, tactile=False)
    _one_line_error(
        capsys, train_args(vision, tmp_path / "run"), "DatasetError", "gel_left_rgb", "gelfusion"
    )


def test_store_with_streams_of_different_lengths_is_one_line(tmp_path, capsys):
    import zarr

    bad = make_store(tmp_path / "bad.zarr", n_episodes=2)
    arr = zarr.open_group(bad, mode="r+")["data/gel_left_rgb"]
    arr.resize((arr.shape[0] - 3, *arr.shape[1:]))
    _one_line_error(capsys, train_args(bad, tmp_path / "run"), "DatasetError", "gel_left_rgb")


def test_unwritable_run_dir_is_one_line(store, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    _one_line_error(capsys, train_args(store, blocker / "run"), "ConfigError", "cannot write")


@pytest.mark.parametrize(
    "override, field",
    [
        ("train.lr=-1", "lr"),
        ("train.warmup_steps=-1", "warmup_steps"),
        ("train.ema_max_decay=1.5", "ema_max_decay"),
    ],
)
def test_out_of_range_hyper_parameter_is_one_line(store, tmp_path, capsys, override, field):
    _one_line_error(
        capsys, train_args(store, tmp_path / "run", overrides=[override]), "ConfigError", field
    )


def test_wandb_requested_but_not_installed_is_one_line(store, tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("wandb") is not None:
        pytest.skip("wandb is installed here")  # this test is about its absence (the default)
    args = train_args(store, tmp_path / "run", overrides=["train.log_backend=wandb"])
    _one_line_error(capsys, args, "ConfigError", "wandb")
