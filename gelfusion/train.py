"""The Trainer: one loop from a laptop CPU to several GPUs (HF accelerate, PyTorch DDP).

As the paper trains: AdamW (betas 0.95/0.999, eps 1e-8, wd 1e-6) with the pretrained encoder in
its own parameter group, cosine schedule with linear warm-up, bf16 autocast where the device has
it, EMA of the weights (Diffusion Policy's schedule) used for validation and export.

Run directory:
    config.yaml          the resolved config, written before anything else
    checkpoints/latest   -> step_XXXXXX/ (see gelfusion/training/checkpoint.py), and `best`
    tb/                  TensorBoard events (or a wandb run when train.log_backend=wandb)
    metrics.jsonl        one JSON line per log event (train and validation)
    policy/              the EMA policy, `GelFusionPolicy.from_pretrained(RUN_DIR/policy)`

`resume=True` continues from checkpoints/latest bit-identically (the data order, the augmentation
seeds and every RNG are part of the checkpoint). An existing non-empty run directory is refused
unless `resume` or `overwrite` is given, so a typo never mixes or deletes two runs' files.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

from gelfusion.config import ExperimentConfig, to_dict
from gelfusion.errors import CheckpointError, ConfigError, GelfusionError, TrainingError
from gelfusion.schema import ACTION, TACTILE_KEYS
from gelfusion.threads import ThreadGovernor, apply_train_threads
from gelfusion.training import checkpoint as ckpt
from gelfusion.training.ema import EMA
from gelfusion.training.features import frame_feature_tables
from gelfusion.training.logs import Meter, append_metrics, truncate_metrics
from gelfusion.training.order import EpochBatches, SeededSamples, take_over_weights
from gelfusion.training.setup import (
    build_datasets,
    check_batch_size,
    check_logger,
    check_resume_config,
    prepare_run_dir,
    resolve_mixed_precision,
)

log = logging.getLogger(__name__)


ACTION_ERROR_WINDOWS = 256  # validation windows whose chunks are denoised each validation
EXECUTED_ACTIONS = 6  # the evaluation agent's default n_action_steps


@dataclass
class TrainResult:
    """What a finished `Trainer.fit()` reports."""

    step: int
    epoch: int
    train_loss: float | None  # mean over the last log interval
    val_loss: float | None  # EMA validation loss after the last epoch
    best_val_loss: float | None
    run_dir: Path
    policy_dir: Path


class _LossModule(nn.Module):
    """DDP syncs gradients through `forward` only, so route `compute_loss` through it."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict):
        return self.policy.compute_loss(batch)


class Trainer:
    """Builds everything from an `ExperimentConfig` and a store; `fit()` runs the loop."""

    def __init__(
        self,
        cfg: ExperimentConfig,
        store: str | Path,
        run_dir: str | Path,
        *,
        resume: bool = False,
        overwrite: bool = False,
        progress: bool = True,
    ):
        from accelerate import Accelerator
        from accelerate.utils import DistributedDataParallelKwargs, set_seed
        from diffusers.optimization import get_scheduler

        from gelfusion.models.policy import GelFusionPolicy

        self.cfg, t = cfg, cfg.train
        self.run_dir, self.progress = Path(run_dir), progress
        check_logger(t.log_backend)
        if cfg.data.feature_views > 1 and not cfg.policy.freeze_encoders:
            raise ConfigError(
                f"data.feature_views={cfg.data.feature_views} views a cache of frozen features: "
                "needs policy.freeze_encoders=true"
            )
        self.acc = acc = Accelerator(
            cpu=not torch.cuda.is_available(),  # CPU DDP (gloo) under torchrun / accelerate launch
            mixed_precision=resolve_mixed_precision(t.mixed_precision),
            log_with=t.log_backend,
            project_dir=str(self.run_dir),
            kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=False)],
        )
        check_batch_size(t.batch_size, acc.num_processes)
        self.train_ds, self.val_ds = build_datasets(cfg, Path(store))  # validates store vs preset
        self._run_lock = prepare_run_dir(acc, cfg, self.run_dir, resume=resume, overwrite=overwrite)
        try:  # a failure from here on releases the run directory at once
            set_seed(t.seed)  # identical initial weights on every process
            self.policy = GelFusionPolicy(cfg.policy)
            self._fit_normalizer()
            groups = self.policy.parameter_groups(t.lr, t.vision_lr, t.weight_decay)
            # fused: one kernel over all parameters (on a CPU the default loops over ~350 tensors)
            self.optimizer = torch.optim.AdamW(
                groups, lr=t.lr, betas=t.betas, eps=t.eps, fused=acc.device.type in ("cpu", "cuda")
            )
            self.steps_per_epoch = len(self._train_batches())
            self.total_steps = t.max_steps or t.epochs * self.steps_per_epoch
            self.epochs = math.ceil(self.total_steps / self.steps_per_epoch)
            if t.warmup_steps >= self.total_steps and acc.is_main_process:
                log.warning(
                    "train.warmup_steps=%d >= the run's %d steps: lr never reaches train.lr",
                    t.warmup_steps,
                    self.total_steps,
                )
            self.scheduler = get_scheduler(  # diffusers' "constant" would skip the warm-up
                "constant_with_warmup" if t.lr_schedule == "constant" else t.lr_schedule,
                self.optimizer,
                num_warmup_steps=t.warmup_steps,
                num_training_steps=self.total_steps,
            )
            self.policy.to(acc.device)
            if cfg.policy.freeze_encoders:
                self._cache_features()
            self.ema = EMA(self.policy, t.ema_power, t.ema_max_decay) if t.ema else None
            self.model, self.optimizer = acc.prepare(_LossModule(self.policy), self.optimizer)
            self.loader = self._train_loader()
            if acc.device.type == "cpu":  # after the cache: encoding frames uses every core
                self._threads_before = torch.get_num_threads()  # given back by close()
                self.threads = ThreadGovernor(max_threads=apply_train_threads(t.cpu_threads))
            else:
                self.threads = ThreadGovernor()
            self.step, self.epoch, self.batch_in_epoch = 0, 0, 0
            self.best_val_loss: float | None = None
            set_seed(t.seed, device_specific=True)  # a different diffusion-noise stream per process
            if resume:
                self._resume()
        except BaseException:
            self.close()
            raise

    def __del__(self) -> None:
        self.close()

    # ------------------------------------------------------------------------------ the loop
    def fit(self) -> TrainResult:
        t = self.cfg.train
        self._start_logging()
        bar, meter, train_log, val_loss = self._progress_bar(), Meter(), {}, None
        while self.step < self.total_steps:
            self.loader.batch_sampler.set_epoch(self.epoch, start_batch=self.batch_in_epoch)
            for batch in self._batches():
                self.threads.step()  # yields cores to busy neighbours (when enabled)
                loss, info = self.train_step(self._to_device(batch))
                self.step, self.batch_in_epoch = self.step + 1, self.batch_in_epoch + 1
                meter.add(loss, info)
                if self.step % t.log_every_steps == 0 or self.step == self.total_steps:
                    train_log = self._log_train(meter, bar)
                bar.update(1)
                if self._periodic_checkpoint_due():
                    self._save(links=("latest",))
                if self.step >= self.total_steps:
                    break
            if self.batch_in_epoch == self.steps_per_epoch:  # a whole epoch is done
                self.epoch, self.batch_in_epoch = self.epoch + 1, 0
            val_loss = self._end_of_epoch(finished=self.step >= self.total_steps)
        bar.close()
        self._check_replicas()
        policy_dir = self._export()
        self.acc.end_training()
        self.close()
        return TrainResult(
            self.step,
            self.epoch,
            train_log.get("train/loss"),
            val_loss,
            self.best_val_loss,
            self.run_dir,
            policy_dir,
        )

    def close(self) -> None:
        """Release the run directory (the lock also goes when the process ends) and give the
        process back its torch thread count (`train.cpu_threads` is the run's, not the process's)."""
        if getattr(self, "_run_lock", None) is not None:
            os.close(self._run_lock)
            self._run_lock = None
        if getattr(self, "_threads_before", None) is not None:
            torch.set_num_threads(self._threads_before)
            self._threads_before = None

    def _batches(self):
        """The loader's batches; a store error re-raised from a DataLoader worker keeps its one
        line (torch prepends the worker's traceback to the message)."""
        try:
            yield from self.loader
        except GelfusionError as e:
            lines = [line for line in str(e).splitlines() if line.strip()]
            if len(lines) > 1 and lines[-1].startswith(f"{type(e).__module__}."):
                raise type(e)(lines[-1].split(": ", 1)[-1]) from None
            raise

    def _check_finite(self, what: str) -> None:
        """A diverged run stops with one line instead of checkpointing or exporting NaN weights.
        The same verdict on every process: the weights are identical, the loss is reduced."""
        t = self.cfg.train
        raise TrainingError(
            f"train: {what} at step {self.step} (train.lr={t.lr:g}, train.grad_clip="
            f"{t.grad_clip}); lower train.lr or set train.grad_clip. Nothing was exported; the "
            "last finite checkpoint is kept"
        )

    def _weights_finite(self) -> bool:
        return all(bool(torch.isfinite(p).all()) for p in self.policy.parameters())

    def train_step(self, batch: dict) -> tuple[torch.Tensor, dict]:
        """One optimizer step on a device batch: loss (DDP, autocast), backward, clip, AdamW, LR, EMA."""
        loss, info = self.model(batch)
        self.acc.backward(loss)
        if self.cfg.train.grad_clip is not None:
            self.acc.clip_grad_norm_(self.model.parameters(), self.cfg.train.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update(self.policy)
        return loss, info

    def _periodic_checkpoint_due(self) -> bool:
        """Every `checkpoint_every_steps` steps, except where `_end_of_epoch` saves anyway."""
        every = self.cfg.train.checkpoint_every_steps
        boundary = self.batch_in_epoch == self.steps_per_epoch or self.step >= self.total_steps
        return bool(every) and self.step % every == 0 and not boundary

    def _end_of_epoch(self, finished: bool) -> float | None:
        """Validate (EMA) every `val_every` epochs; save `latest` every `checkpoint_every` epochs,
        at the end, and whenever the validation loss improves (then also `best`)."""
        t, val_loss = self.cfg.train, None
        links = ("latest",) if finished or self.epoch % t.checkpoint_every == 0 else ()
        if finished or self.epoch % t.val_every == 0:
            val_loss = self.validate()
            if val_loss is not None and (
                self.best_val_loss is None or val_loss < self.best_val_loss
            ):
                self.best_val_loss, links = val_loss, ("latest", "best")
        if links:
            self._save(links=links)
        return val_loss

    @torch.no_grad()
    def validate(self) -> float | None:
        """Mean diffusion loss of the EMA policy on the held-out episodes (all processes)."""
        if self.val_ds is None:
            return None
        acc = self.acc
        policy = self.ema.model if self.ema is not None else self.policy
        was_training, meter = policy.training, Meter()
        policy.eval()
        total = torch.zeros(2, device=acc.device)  # [sum of loss * n, n]
        devices = [acc.device.index or 0] if acc.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices, device_type=acc.device.type):
            # the same noise every epoch, so validation losses compare; training RNG untouched
            torch.manual_seed(self.cfg.train.seed + 7919 * (acc.process_index + 1))
            for batch in self._val_loader():
                batch = self._to_device(batch)
                with acc.autocast():
                    loss, info = policy.compute_loss(batch)
                n = float(batch["action"].shape[0])
                total += torch.stack([loss.float() * n, torch.tensor(n, device=acc.device)])
                meter.add(loss, info)
            errors = self._action_errors(policy)
        policy.train(was_training)
        total = acc.reduce(total, "sum")
        val_loss = (total[0] / total[1]).item()
        attention = {k: v for k, v in meter.flush(acc, "val").items() if "attention" in k}
        self._log({"val/loss": val_loss, "epoch": self.epoch, **errors, **attention})
        return val_loss

    def _action_errors(self, policy) -> dict[str, float]:
        """Open-loop error of the denoised chunks on up to ACTION_ERROR_WINDOWS validation windows:
        mean TCP position and gripper-width error (mm) over the first EXECUTED_ACTIONS actions,
        the part a rollout executes. Comparable across recipes, unlike the diffusion loss."""
        sums = torch.zeros(3, device=self.acc.device)  # [position mm, gripper mm, windows]
        generator = torch.Generator(device=self.acc.device).manual_seed(0)
        for batch in self._val_loader():
            if sums[2] >= ACTION_ERROR_WINDOWS:
                break
            batch = self._to_device(batch)
            with self.acc.autocast():
                cond, reference, _ = policy.encode_observation(batch["obs"])
                sample = policy.denoise(cond, generator)
            with torch.autocast(self.acc.device.type, enabled=False):
                action = policy._actions_from_model(
                    policy.normalizer.unnormalize(ACTION, sample.float()), reference
                )[:, :EXECUTED_ACTIONS]
                truth = batch[ACTION][:, :EXECUTED_ACTIONS].float()
                pos = (action[..., :3] - truth[..., :3]).norm(dim=-1).mean(-1)
                grip = (action[..., 9] - truth[..., 9]).abs().mean(-1)
            sums += torch.stack(
                [
                    1000 * pos.sum(),
                    1000 * grip.sum(),
                    torch.tensor(float(pos.shape[0]), device=sums.device),
                ]
            )
        sums = self.acc.reduce(sums, "sum")
        if sums[2] == 0:
            return {}
        return {
            "val/action_mm": (sums[0] / sums[2]).item(),
            "val/gripper_mm": (sums[1] / sums[2]).item(),
        }

    # ------------------------------------------------------------------------------ data
    def _train_batches(self) -> EpochBatches:
        acc, t = self.acc, self.cfg.train
        return EpochBatches(
            len(self.train_ds),
            t.batch_size,
            rank=acc.process_index,
            world_size=acc.num_processes,
            seed=t.seed,
            weights=take_over_weights(
                self.train_ds, self.cfg.data.take_over_share, self.cfg.data.take_over_gates
            ),
        )

    def _train_loader(self) -> DataLoader:
        workers = self.cfg.data.num_workers
        return DataLoader(
            SeededSamples(self.train_ds),
            batch_sampler=self._train_batches(),
            num_workers=workers,
            persistent_workers=workers > 0,
            pin_memory=self.acc.device.type == "cuda",
            generator=torch.Generator().manual_seed(self.cfg.train.seed),
        )  # not global

    def _val_loader(self) -> DataLoader:
        from torch.utils.data import Subset

        acc = self.acc
        shard = Subset(self.val_ds, range(acc.process_index, len(self.val_ds), acc.num_processes))
        return DataLoader(
            shard,
            batch_size=self.cfg.train.batch_size // acc.num_processes,
            num_workers=self.cfg.data.num_workers,
            generator=torch.Generator().manual_seed(0),
        )

    def _cache_features(self) -> None:
        """Frozen encoders: encode every stored frame once; samples then carry features."""
        start = time.perf_counter()
        d = self.cfg.data
        tables = frame_feature_tables(
            self.policy, self.train_ds, self.acc.device, d.feature_views, self.cfg.train.seed
        )
        for dataset in (self.train_ds, self.val_ds):
            if dataset is not None:
                dataset.attach_features(tables)
        frames = next(iter(tables.values())).shape[-2]
        log.info(
            "cached %s for %d frames (%d view(s)) in %.1f s",
            ", ".join(tables),
            frames,
            d.feature_views,
            time.perf_counter() - start,
        )

    def _to_device(self, batch: dict) -> dict:
        from accelerate.utils import send_to_device

        return send_to_device(batch, self.acc.device, non_blocking=True)

    def _fit_normalizer(self) -> None:
        """Fit on the main process's view of the training episodes (the normaliser's ranges, and
        the no-contact gel of the contact channel), then share every buffer."""
        from accelerate.utils import broadcast_object_list

        if self.acc.is_main_process:
            self.policy.fit_normalizer(self.train_ds.get_lowdim_batch())
            if self.cfg.policy.use_contact:  # the episodes start with the gripper open
                self.policy.fit_contact_background(
                    *(self.train_ds.first_frames(key) for key in TACTILE_KEYS)
                )
                if self.cfg.policy.contact_standardize:
                    self.policy.fit_contact_statistics(
                        *(self.train_ds.spread_frames(key) for key in TACTILE_KEYS)
                    )
        if self.acc.num_processes > 1:
            buffers = [{k: v.cpu() for k, v in self.policy.named_buffers()}]
            broadcast_object_list(buffers)
            for name, value in self.policy.named_buffers():
                value.copy_(buffers[0][name])

    # ------------------------------------------------------------------------------ logging
    def _start_logging(self) -> None:
        if self.cfg.train.log_backend == "wandb":
            kwargs = {"wandb": {"dir": str(self.run_dir), "name": self.run_dir.name}}
            self.acc.init_trackers("gelfusion", config=to_dict(self.cfg), init_kwargs=kwargs)
        else:  # purge_step hides events a killed run wrote after its last checkpoint
            self.acc.init_trackers("tb", init_kwargs={"tensorboard": {"purge_step": self.step}})
        acc, c = self.acc, self.cfg
        if not acc.is_main_process:
            return
        val = len(self.val_ds) if self.val_ds is not None else 0
        log.info(
            f"{c.preset}/{c.size} on {acc.num_processes} x {acc.device.type}"
            f"{f', torch threads {torch.get_num_threads()}' if acc.device.type == 'cpu' else ''}, "
            f"{acc.mixed_precision}; {self.total_steps} steps ({self.epochs} epochs of "
            f"{self.steps_per_epoch}), batch {c.train.batch_size}, {len(self.train_ds)} train / "
            f"{val} val windows"
        )
        if c.train.log_backend == "tensorboard":
            log.info(f"run directory {self.run_dir}; tensorboard --logdir {self.run_dir / 'tb'}")

    def _progress_bar(self):
        from tqdm.auto import tqdm

        return tqdm(
            total=self.total_steps,
            initial=self.step,
            dynamic_ncols=True,
            desc=f"{self.cfg.preset}/{self.cfg.size}",
            disable=not (self.progress and self.acc.is_main_process),
        )

    def _log_train(self, meter: Meter, bar) -> dict:
        values = meter.flush(self.acc, "train", self.cfg.train.batch_size)
        values["train/lr"] = self.scheduler.get_last_lr()[-1]  # the main group's
        if not math.isfinite(values.get("train/loss", 0.0)):
            self._check_finite(f"the training loss is {values['train/loss']}")
        self._log(values)
        bar.set_postfix(
            loss=f"{values['train/loss']:.4f}",
            lr=f"{values['train/lr']:.2e}",
            samples_s=f"{values['train/samples_per_s']:.1f}",
        )
        return values

    def _log(self, values: dict) -> None:
        """To the tracker (numbers) and to metrics.jsonl (everything); main process only."""
        self.acc.log(
            {k: v for k, v in values.items() if isinstance(v, int | float)}, step=self.step
        )
        if self.acc.is_main_process:
            append_metrics(self.run_dir / "metrics.jsonl", self.step, values)

    # ------------------------------------------------------------------------------ state
    def _save(self, links: tuple[str, ...]) -> None:
        """Checkpoint the full training state (every process's RNG included); main writes it."""
        from accelerate.utils import gather_object

        if not self._weights_finite():
            self._check_finite("the weights are NaN or infinite")
        rng = gather_object([ckpt.rng_state()])  # one entry per process
        if self.acc.is_main_process:
            state = {
                "policy": self.policy.state_dict(),
                "ema": self.ema.state_dict() if self.ema is not None else None,
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "rng": rng,
            }
            meta = {
                "step": self.step,
                "epoch": self.epoch,
                "batch_in_epoch": self.batch_in_epoch,
                "best_val_loss": self.best_val_loss,
                "num_processes": self.acc.num_processes,
                "torch": torch.__version__,
                "config": to_dict(self.cfg),
            }
            ckpt.save_checkpoint(self.run_dir / "checkpoints", state, meta, links)
        self.acc.wait_for_everyone()

    def _resume(self) -> None:
        from accelerate.utils import set_seed

        root = self.run_dir / "checkpoints"
        path = ckpt.find_checkpoint(root, "latest")
        if path is None:
            log.warning("%s: no checkpoint yet, so the run starts again from step 0", root)
            return
        state, meta = ckpt.load_checkpoint(path)
        check_resume_config(meta.get("config", {}), to_dict(self.cfg), path)
        try:
            self.policy.load_state_dict(state["policy"])
            if self.ema is not None:
                self.ema.load_state_dict(state["ema"])
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
        except (RuntimeError, KeyError, ValueError, TypeError) as e:
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise CheckpointError(f"{path}: does not fit this model/optimizer ({first})") from None
        self.step, self.epoch = int(meta["step"]), int(meta["epoch"])
        self.batch_in_epoch, self.best_val_loss = int(meta["batch_in_epoch"]), meta["best_val_loss"]
        rng = state["rng"]
        if len(rng) == self.acc.num_processes:
            ckpt.set_rng_state(rng[self.acc.process_index])
        else:  # a different process count cannot replay the noise streams anyway
            log.warning(
                "%s was written by %d processes, this run has %d: fresh noise streams",
                path,
                len(rng),
                self.acc.num_processes,
            )
            set_seed(self.cfg.train.seed + self.step, device_specific=True)
        if self.acc.is_main_process:
            truncate_metrics(self.run_dir / "metrics.jsonl", self.step)
            log.info("resumed from %s (step %d, epoch %d)", path, self.step, self.epoch)

    def _check_replicas(self) -> None:
        """Every process must end with bit-identical weights; record the digests, fail loudly."""
        from accelerate.utils import gather_object

        digests = gather_object([ckpt.state_digest(self.policy)])
        if self.acc.is_main_process:
            self._log({"replica_digests": digests})
        if len(set(digests)) != 1:
            raise RuntimeError(f"DDP replicas diverged: weight digests {digests}")

    def _export(self) -> Path:
        """RUN_DIR/policy: the EMA weights, config and normaliser, swapped in atomically."""
        out = self.run_dir / "policy"
        policy = self.ema.model if self.ema is not None else self.policy
        if not all(bool(torch.isfinite(p).all()) for p in policy.parameters()):
            self._check_finite("the exported (EMA) weights are NaN or infinite")
        if self.acc.is_main_process:
            tmp, old = self.run_dir / ".policy.tmp", self.run_dir / ".policy.old"
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(old, ignore_errors=True)
            try:  # a failure (full disk) leaves the previous export and no temporary
                policy.save_pretrained(tmp, experiment_config=self.cfg)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            if out.exists():
                os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        self.acc.wait_for_everyone()
        return out


def train(cfg: ExperimentConfig, store: str | Path, run_dir: str | Path, **kwargs) -> TrainResult:
    """Train `cfg` on `store` into `run_dir` (see `Trainer`)."""
    trainer = Trainer(cfg, store, run_dir, **kwargs)
    try:
        return trainer.fit()
    finally:
        trainer.close()
