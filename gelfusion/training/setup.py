"""Everything the Trainer checks before the first step: run directory, config on resume, device
precision, and the store against what the preset needs. Each failure is one line."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
from pathlib import Path
from typing import Any

import torch

from gelfusion.config import ExperimentConfig, from_dict, load_config, save_config, to_dict
from gelfusion.data.validation import chunk_file_problems
from gelfusion.errors import ConfigError, DatasetError, GelfusionError, TrainingError
from gelfusion.io import atomic_path, lock_directory

log = logging.getLogger(__name__)

RUN_FILES = (
    "config.yaml",
    "checkpoints",
    "tb",
    "metrics.jsonl",
    "policy",
    ".policy.tmp",
    ".policy.old",
)


# ----------------------------------------------------------------------------- precision
def cpu_has_bf16() -> bool:
    """True when the CPU computes bf16 natively (AVX-512 BF16 or AMX), where autocast pays off."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def resolve_mixed_precision(choice: str) -> str:
    """'auto' -> 'bf16' where the device supports it, else 'no'; an impossible 'bf16' is an error."""
    if torch.cuda.is_available():
        supported = torch.cuda.is_bf16_supported()
        if choice == "bf16" and not supported:
            raise ConfigError(
                f"train.mixed_precision='bf16': {torch.cuda.get_device_name()} has no bf16"
            )
    else:
        supported = cpu_has_bf16()  # 'bf16' on other CPUs still runs (emulated, slowly)
    if choice == "auto":
        return "bf16" if supported else "no"
    return choice


def check_logger(backend: str) -> None:
    """wandb is optional: asking for it without it installed is a one-line error, not a crash."""
    import importlib.util

    if backend == "wandb" and importlib.util.find_spec("wandb") is None:
        raise ConfigError(
            "train.log_backend='wandb' but wandb is not installed "
            "(pip install 'gelfusion[wandb]', or use tensorboard)"
        )


def check_batch_size(batch_size: int, num_processes: int) -> None:
    if batch_size % num_processes:
        raise ConfigError(
            f"train.batch_size={batch_size} must be divisible by the {num_processes} "
            "processes (it is the batch over all devices)"
        )


# ----------------------------------------------------------------------------- configs
# Fields a resumed run may change: they touch neither the numbers nor the data order.
RESUME_MAY_CHANGE = {"data.num_workers", "train.log_backend", "train.log_every_steps"}


def first_difference(a: Any, b: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first dotted key where two nested dicts differ (RESUME_MAY_CHANGE aside), with both
    values; None if equal."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            where = f"{path}.{key}" if path else key
            found = (
                None
                if where in RESUME_MAY_CHANGE
                else first_difference(a.get(key), b.get(key), where)
            )
            if found:
                return found
        return None
    return None if a == b else (path, a, b)


def check_resume_config(saved: dict, current: dict, where: Path, error=None) -> None:
    """Refuse to resume under a config other than the one the run was started with. A field the
    saved config lacks (added to gelfusion since the run started) counts as its default."""
    with contextlib.suppress(GelfusionError):  # else not a config this version reads: as is
        saved = to_dict(from_dict(saved))
    diff = first_difference(saved, current)
    if diff:
        key, old, new = diff
        from gelfusion.errors import CheckpointError

        raise (error or CheckpointError)(
            f"{where} was made with {key}={old!r}, this command gives {key}={new!r}; resume with "
            "the same settings (or just `gelfusion train --out RUN_DIR --resume`) or use a new --out"
        )


# ----------------------------------------------------------------------------- run directory
def _is_nonempty_dir(path: Path) -> bool:
    return path.is_dir() and any(path.iterdir())


def _holds_a_run(run_dir: Path) -> bool:
    """A gelfusion run directory: its config.yaml (written before anything else) is a config.
    Other run-like names alone (tb/, policy/, checkpoints/) prove nothing: users have those too."""
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        return False
    try:
        load_config(config_file)
    except Exception:  # noqa: BLE001 - unreadable or not ours: not a run
        return False
    return True


def lock_run_dir(run_dir: Path) -> int:
    """One process per run directory (as the episode store has one writer). Returns the lock's
    descriptor, to keep open while training."""
    fd = lock_directory(run_dir)
    if fd is None:
        raise TrainingError(
            f"--out {run_dir}: another training process is using this run directory; wait for "
            "it to finish or use another --out"
        )
    return fd


def _prepare(cfg: ExperimentConfig, run_dir: Path, resume: bool, overwrite: bool) -> int:
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {run_dir}: exists and is not a directory")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {run_dir}: cannot write there ({e.strerror or e})") from None
    lock = lock_run_dir(run_dir)  # before anything is read, deleted or written
    try:
        _prepare_locked(cfg, run_dir, resume, overwrite)
    except BaseException:
        os.close(lock)
        raise
    return lock


def _prepare_locked(cfg: ExperimentConfig, run_dir: Path, resume: bool, overwrite: bool) -> None:
    config_file = run_dir / "config.yaml"
    if _is_nonempty_dir(run_dir):
        is_run = _holds_a_run(run_dir)
        if resume and config_file.exists():
            saved = to_dict(load_config(config_file))
            check_resume_config(saved, to_dict(cfg), config_file, error=ConfigError)
        elif resume:
            raise ConfigError(
                f"--out {run_dir}: not a gelfusion run directory (no config.yaml), "
                "nothing to resume"
            )
        elif overwrite and is_run:
            for name in RUN_FILES:
                target = run_dir / name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                elif target.exists() or target.is_symlink():
                    target.unlink()
        elif overwrite:
            raise ConfigError(
                f"--out {run_dir}: not empty and not a gelfusion run (no readable config.yaml);"
                " refusing to delete anything in it, choose another --out"
            )
        else:
            raise ConfigError(
                f"--out {run_dir}: not empty; pass --resume to continue the run in it "
                "or --overwrite to replace it (or choose another --out)"
            )
    elif resume:
        log.warning("%s: nothing to resume yet, starting a new run", run_dir)
    try:
        probe = run_dir / f".write-test-{os.getpid()}"
        probe.write_text("ok")
        probe.unlink()
        if not config_file.exists():
            with atomic_path(config_file) as tmp:  # the .yaml suffix picks YAML
                save_config(cfg, tmp)
    except OSError as e:
        raise ConfigError(f"--out {run_dir}: cannot write there ({e.strerror or e})") from None


def prepare_run_dir(
    acc, cfg: ExperimentConfig, run_dir: Path, *, resume: bool, overwrite: bool
) -> int | None:
    """Main process locks, creates/checks RUN_DIR and writes config.yaml; its error reaches every
    process. Returns the main process's lock descriptor (None elsewhere), held for the run."""
    from accelerate.utils import broadcast_object_list

    error: list = [None]
    lock = None
    if acc.is_main_process:
        try:
            lock = _prepare(cfg, run_dir, resume, overwrite)
        except GelfusionError as e:
            error = [(type(e), str(e))]
    if acc.num_processes > 1:
        broadcast_object_list(error)
    if error[0] is not None:
        cls, message = error[0]
        raise cls(message)
    return lock


# ----------------------------------------------------------------------------- data
def required_keys(cfg: ExperimentConfig) -> tuple[str, ...]:
    """Store keys the preset reads: its images plus the proprioception."""
    from gelfusion.schema import PROPRIO_KEYS

    return (*cfg.policy.image_shapes, *PROPRIO_KEYS)


def open_store_for(cfg: ExperimentConfig, store: Path):
    """Open and validate the store, and check it holds every stream the preset needs."""
    from gelfusion.data.episodes import EpisodeStore

    if not store.exists():
        raise DatasetError(f"--data {store}: no such episode store")
    episodes = EpisodeStore(store)  # validates lengths, dtypes, shapes, NaN
    missing = [k for k in required_keys(cfg) if k not in episodes]
    if missing:
        raise DatasetError(
            f"{store.name}: has no data/{missing[0]}, which preset {cfg.preset!r} needs "
            f"(store has: {', '.join(episodes.keys)}; vision_only needs no tactile images)"
        )
    episodes.validate(required=required_keys(cfg))
    if episodes.n_episodes == 0:
        raise DatasetError(f"{store.name}: has no episodes")
    damaged = chunk_file_problems(episodes)  # missing or torn chunk files, before the first step
    if damaged:
        extra = (
            f" (and {len(damaged) - 1} more; see gelfusion inspect --check)"
            if len(damaged) > 1
            else ""
        )
        raise DatasetError(damaged[0] + extra)
    return episodes


def build_datasets(cfg: ExperimentConfig, store: Path):
    """(train, val or None) SequenceDatasets of the preset's keys, sizes and horizons."""
    from gelfusion.data.dataset import DEFAULT_CACHE_BYTES, SequenceDataset
    from gelfusion.data.transforms import Augmentation

    episodes = open_store_for(cfg, store)
    p, d = cfg.policy, cfg.data
    jitter = (
        {}
        if d.color_jitter
        else {"brightness": 0.0, "contrast": 0.0, "saturation": 0.0, "hue": 0.0}
    )
    train = SequenceDataset(
        episodes,
        image_sizes=p.image_shapes,
        n_obs_steps=p.n_obs_steps,
        tactile_obs_steps=p.tactile_obs_steps,
        action_horizon=p.action_horizon,
        obs_stride=p.obs_stride,
        split="train",
        val_ratio=d.val_ratio,
        seed=d.seed,
        augment=d.augment,
        augmentation=Augmentation(crop_ratio=d.crop_ratio, **jitter),
        cache_bytes=DEFAULT_CACHE_BYTES if d.cache_images else 0,
    )
    episodes.close()
    val = train.get_validation_dataset()
    if len(train) < cfg.train.batch_size:
        raise DatasetError(
            f"{store.name}: the training split has {len(train)} windows, fewer than "
            f"train.batch_size={cfg.train.batch_size}"
        )
    return train, (val if len(val) else None)
