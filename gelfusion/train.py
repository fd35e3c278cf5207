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

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

from gelfusion.config import ExperimentConfig, to_dict
from gelfusion.errors import CheckpointError
from gelfusion.training import checkpoint as ckpt
from gelfusion.training.ema import EMA
from gelfusion.training.order import EpochBatches, SeededSamples
from gelfusion.training.setup import (
    build_datasets,
    check_resume_config,
    prepare_run_dir,
    resolve_mixed_precision,
)

log = logging.getLogger(__name__)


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
        self.acc = acc = Accelerator(
            cpu=not torch.cuda.is_available(),  # CPU DDP (gloo) under torchrun / accelerate launch
            mixed_precision=resolve_mixed_precision(t.mixed_precision),
            log_with=t.log_backend,
            project_dir=str(self.run_dir),
            kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=False)],
        )
        if t.batch_size % acc.num_processes:
            from gelfusion.errors import ConfigError

            raise ConfigError(
                f"train.batch_size={t.batch_size} must be divisible by the "
                f"{acc.num_processes} processes (it is the batch over all devices)"
            )
        self.train_ds, self.val_ds = build_datasets(cfg, Path(store))  # validates store vs preset
        prepare_run_dir(acc, cfg, self.run_dir, resume=resume, overwrite=overwrite)

        set_seed(t.seed)  # identical initial weights on every process
        self.policy = GelFusionPolicy(cfg.policy)
        self._fit_normalizer()
        self.optimizer = torch.optim.AdamW(
            self.policy.parameter_groups(
                lr=t.lr, vision_lr=t.vision_lr, weight_decay=t.weight_decay
            ),
            lr=t.lr,
            betas=t.betas,
            eps=t.eps,
            weight_decay=t.weight_decay,
        )
        self.steps_per_epoch = len(self._train_batches())
        self.total_steps = t.max_steps or t.epochs * self.steps_per_epoch
        self.epochs = math.ceil(self.total_steps / self.steps_per_epoch)
        if t.warmup_steps >= self.total_steps:
            log.warning(
                "train.warmup_steps=%d >= the run's %d steps: the learning rate never "
                "reaches train.lr",
                t.warmup_steps,
                self.total_steps,
            )
        self.scheduler = get_scheduler(
            t.lr_schedule,
            self.optimizer,
            num_warmup_steps=t.warmup_steps,
            num_training_steps=self.total_steps,
        )
        self.policy.to(acc.device)
        self.ema = EMA(self.policy, t.ema_power, t.ema_max_decay) if t.ema else None
        self.model, self.optimizer = acc.prepare(_LossModule(self.policy), self.optimizer)
        self.loader = self._train_loader()
        self.step, self.epoch, self.batch_in_epoch = 0, 0, 0
        self.best_val_loss: float | None = None
        set_seed(t.seed, device_specific=True)  # a different diffusion-noise stream per process
        if resume:
            self._resume()

    # ------------------------------------------------------------------------------ the loop
    def fit(self) -> TrainResult:
        acc, t = self.acc, self.cfg.train
        self._start_logging()
        bar = self._progress_bar()
        train_loss = val_loss = None
        loss_sum, attn_sum, n_logged, tic = torch.zeros((), device=acc.device), None, 0, time.time()
        while self.step < self.total_steps:
            self.loader.batch_sampler.set_epoch(self.epoch, start_batch=self.batch_in_epoch)
            for batch in self.loader:
                batch = self._to_device(batch)
                loss, info = self.model(batch)
                acc.backward(loss)
                if t.grad_clip is not None:
                    acc.clip_grad_norm_(self.model.parameters(), t.grad_clip)
                self.optimizer.step()
                self.scheduler.step()
                self.optimizer.zero_grad(set_to_none=True)
                if self.ema is not None:
                    self.ema.update(self.policy)
                self.step, self.batch_in_epoch = self.step + 1, self.batch_in_epoch + 1

                loss_sum += loss.detach()
                attn_sum = _add_attention(attn_sum, info)
                n_logged += 1
                if self.step % t.log_every_steps == 0 or self.step == self.total_steps:
                    train_loss = acc.reduce(loss_sum / n_logged, "mean").item()
                    rate = n_logged * t.batch_size / (time.time() - tic)
                    lr = self.scheduler.get_last_lr()[0]
                    self._log(
                        {
                            "train/loss": train_loss,
                            "train/lr": lr,
                            "train/samples_per_s": rate,
                            **self._attention_log("train", attn_sum, n_logged),
                        }
                    )
                    bar.set_postfix(
                        loss=f"{train_loss:.4f}", lr=f"{lr:.2e}", samples_s=f"{rate:.1f}"
                    )
                    loss_sum.zero_()
                    attn_sum, n_logged, tic = None, 0, time.time()
                bar.update(1)
                end_of_epoch = self.batch_in_epoch == self.steps_per_epoch
                if (
                    t.checkpoint_every_steps
                    and self.step % t.checkpoint_every_steps == 0
                    and not end_of_epoch
                    and self.step < self.total_steps
                ):
                    self._save(links=("latest",))
                if self.step >= self.total_steps:
                    break
            # end of an epoch (or of the run): validate with the EMA weights, checkpoint
            finished = self.step >= self.total_steps
            if self.batch_in_epoch == self.steps_per_epoch:
                self.epoch, self.batch_in_epoch = self.epoch + 1, 0
            links = ("latest",) if finished or self.epoch % t.checkpoint_every == 0 else ()
            if finished or self.epoch % t.val_every == 0:
                val_loss = self.validate()
                if val_loss is not None and (
                    self.best_val_loss is None or val_loss < self.best_val_loss
                ):
                    self.best_val_loss = val_loss
                    links = ("latest", "best")
            if links:
                self._save(links=links)
        bar.close()
        self._check_replicas()
        policy_dir = self._export()
        acc.end_training()
        return TrainResult(
            self.step,
            self.epoch,
            train_loss,
            val_loss,
            self.best_val_loss,
            self.run_dir,
            policy_dir,
        )

    @torch.no_grad()
    def validate(self) -> float | None:
        """Mean diffusion loss of the EMA policy on the held-out episodes (all processes)."""
        if self.val_ds is None:
            return None
        acc = self.acc
        policy = self.ema.model if self.ema is not None else self.policy
        was_training = policy.training
        policy.eval()
        total = torch.zeros(2, device=acc.device)  # [sum of loss * n, n]
        attn_sum, n_batches = None, 0
        devices = [acc.device.index or 0] if acc.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices, device_type=acc.device.type):
            # the same noise every epoch, so validation losses compare; training RNG untouched
            torch.manual_seed(self.cfg.train.seed + 7919 * (acc.process_index + 1))
            for batch in self._val_loader():
                batch = self._to_device(batch)
                with acc.autocast():
                    loss, info = policy.compute_loss(batch)
                n = next(iter(batch["obs"].values())).shape[0]
                total += torch.stack([loss.float() * n, torch.tensor(float(n), device=acc.device)])
                attn_sum = _add_attention(attn_sum, info)
                n_batches += 1
        policy.train(was_training)
        total = acc.reduce(total, "sum")
        val_loss = (total[0] / total[1]).item()
        self._log(
            {
                "val/loss": val_loss,
                "epoch": self.epoch,
                **self._attention_log("val", attn_sum, n_batches),
            }
        )
        return val_loss

    # ------------------------------------------------------------------------------ data
    def _train_batches(self) -> EpochBatches:
        acc = self.acc
        return EpochBatches(
            len(self.train_ds),
            self.cfg.train.batch_size,
            rank=acc.process_index,
            world_size=acc.num_processes,
            seed=self.cfg.train.seed,
        )

    def _train_loader(self) -> DataLoader:
        workers = self.cfg.data.num_workers
        return DataLoader(
            SeededSamples(self.train_ds),
            batch_sampler=self._train_batches(),
            num_workers=workers,
            persistent_workers=workers > 0,
            pin_memory=self.acc.device.type == "cuda",
            generator=torch.Generator().manual_seed(self.cfg.train.seed),  # not the global RNG
        )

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

    def _to_device(self, batch: dict) -> dict:
        from accelerate.utils import send_to_device

        return send_to_device(batch, self.acc.device, non_blocking=True)

    def _fit_normalizer(self) -> None:
        """Fit on the main process's view of the training episodes, then share every buffer."""
        from accelerate.utils import broadcast_object_list

        if self.acc.is_main_process:
            self.policy.fit_normalizer(self.train_ds.get_lowdim_batch())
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
        if self.acc.is_main_process:
            log.info(
                "%s/%s on %d x %s, %s; %d steps (%d epochs of %d), batch %d, %d train / %s "
                "val windows",
                self.cfg.preset,
                self.cfg.size,
                self.acc.num_processes,
                self.acc.device.type,
                self.acc.mixed_precision,
                self.total_steps,
                self.epochs,
                self.steps_per_epoch,
                self.cfg.train.batch_size,
                len(self.train_ds),
                len(self.val_ds) if self.val_ds is not None else 0,
            )

    def _progress_bar(self):
        from tqdm.auto import tqdm

        return tqdm(
            total=self.total_steps,
            initial=self.step,
            dynamic_ncols=True,
            desc=f"{self.cfg.preset}/{self.cfg.size}",
            disable=not (self.progress and self.acc.is_main_process),
        )

    def _log(self, values: dict) -> None:
        """To the tracker and to metrics.jsonl (main process only)."""
        self.acc.log(
            {k: v for k, v in values.items() if isinstance(v, int | float)}, step=self.step
        )
        if self.acc.is_main_process:
            with open(self.run_dir / "metrics.jsonl", "a") as f:
                f.write(json.dumps({"step": self.step, **values}) + "\n")

    def _attention_log(self, prefix: str, total, n: int) -> dict:
        if total is None or n == 0:
            return {}
        mean = self.acc.reduce(total / n, "mean").tolist()
        return {
            f"{prefix}/attention_{k}": v for k, v in zip(("W_V", "W_T_left", "W_T_right"), mean)
        }

    # ------------------------------------------------------------------------------ state
    def _save(self, links: tuple[str, ...]) -> None:
        """Checkpoint the full training state (every process's RNG included); main writes it."""
        from accelerate.utils import gather_object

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
            _truncate_metrics(self.run_dir / "metrics.jsonl", self.step)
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
        import os
        import shutil

        out = self.run_dir / "policy"
        if self.acc.is_main_process:
            policy = self.ema.model if self.ema is not None else self.policy
            tmp, old = self.run_dir / ".policy.tmp", self.run_dir / ".policy.old"
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.rmtree(old, ignore_errors=True)
            policy.save_pretrained(tmp)
            if out.exists():
                os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        self.acc.wait_for_everyone()
        return out


def _add_attention(total: torch.Tensor | None, info: dict) -> torch.Tensor | None:
    """Running sum of the batch-mean fusion weights [W_V, W_T^l, W_T^r] (None: no fusion)."""
    weights = info.get("attention_weights")  # (3,) batch mean, fusion variants only
    if weights is None:
        return total
    return weights.detach().float() if total is None else total + weights.detach().float()


def _truncate_metrics(path: Path, step: int) -> None:
    """Drop lines a killed run logged after the checkpoint it resumes from."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                keep.append(line + "\n")
        except (json.JSONDecodeError, KeyError, TypeError):
            continue  # a line cut short by the kill
    path.write_text("".join(keep))


def train(cfg: ExperimentConfig, store: str | Path, run_dir: str | Path, **kwargs) -> TrainResult:
    """Train `cfg` on `store` into `run_dir` (see `Trainer`)."""
    return Trainer(cfg, store, run_dir, **kwargs).fit()
