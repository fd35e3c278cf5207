"""Resume through accelerate's save_state/load_state vs the Trainer's own checkpoints: bit for bit.

    python benchmarks/resume_accelerate.py

A tiny preset trains 8 steps four ways, each phase in a fresh process (as a killed run resumes):
uninterrupted; 3 steps + `Accelerator.save_state`, then `load_state` + 5 steps; the same without
the restored RNG streams (a control: it must differ, or the comparison proves nothing); 3 steps +
the Trainer's checkpoint, then `--resume`-style 5 steps. Printed: the sha256 digest of the final
policy and EMA weights of each, and the save time. The scheduler, the EMA and the data position
are not `prepare`d objects, so accelerate checkpoints them as registered custom state.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

TOTAL, CUT = 8, 3  # optimizer steps of the run, and where it is cut


class Position:
    """The Trainer's step and data position, in the state_dict form accelerate checkpoints."""

    def __init__(self, trainer):
        self.trainer = trainer

    def state_dict(self) -> dict:
        t = self.trainer
        return {"step": t.step, "epoch": t.epoch, "batch_in_epoch": t.batch_in_epoch}

    def load_state_dict(self, state: dict) -> None:
        t = self.trainer
        t.step, t.epoch, t.batch_in_epoch = (
            state["step"],
            state["epoch"],
            state["batch_in_epoch"],
        )


def make_trainer(store: str, out: str, resume: bool):
    import torch
    from test_train import TINY

    from gelfusion.config import load_preset
    from gelfusion.train import Trainer

    torch.set_num_threads(1)
    overrides = [
        *TINY,
        "train.batch_size=6",
        f"train.max_steps={TOTAL}",
        "data.val_ratio=0",
        "train.log_every_steps=100",
    ]
    cfg = load_preset("gelfusion", "small", overrides)
    trainer = Trainer(cfg, store, out, progress=False, overwrite=not resume, resume=resume)
    trainer.acc.register_for_checkpointing(trainer.scheduler, trainer.ema, Position(trainer))
    return trainer


def train_until(trainer, step: int) -> None:
    """The Trainer's loop (`fit` without logging, validation and periodic saves) up to `step`."""
    while trainer.step < step:
        trainer.loader.batch_sampler.set_epoch(trainer.epoch, start_batch=trainer.batch_in_epoch)
        for batch in trainer.loader:
            trainer.train_step(trainer._to_device(batch))
            trainer.step, trainer.batch_in_epoch = trainer.step + 1, trainer.batch_in_epoch + 1
            if trainer.step >= step:
                break
        if trainer.batch_in_epoch == trainer.steps_per_epoch:
            trainer.epoch, trainer.batch_in_epoch = trainer.epoch + 1, 0


def phase(mode: str, store: str, out: str, state: str) -> dict:
    """One phase in this process; returns digests and timings."""
    import torch

    from gelfusion.training.checkpoint import state_digest

    trainer = make_trainer(store, out, resume=(mode == "own-resume"))
    result: dict = {"mode": mode}
    if mode in ("accelerate-first", "own-first"):
        train_until(trainer, CUT)
        t0 = time.perf_counter()
        if mode == "accelerate-first":
            trainer.acc.save_state(state)
        else:
            trainer._save(("latest",))
        result["save_s"] = time.perf_counter() - t0
        return result
    if mode.startswith("accelerate-resume"):
        trainer.acc.load_state(state)
        if mode.endswith("without-rng"):
            torch.manual_seed(12345)
    train_until(trainer, TOTAL)
    result["policy"] = state_digest(trainer.policy)
    result["ema"] = state_digest(trainer.ema.model)
    return result


def run_phase(mode: str, store: Path, out: Path, state: Path) -> dict:
    cmd = [sys.executable, __file__, "--phase", mode, str(store), str(out), str(state)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    from test_train import make_store

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        store = make_store(tmp / "store.zarr", n_episodes=4, length=10)
        rows = [run_phase("uninterrupted", store, tmp / "ref", tmp / "none")]
        saved = run_phase("accelerate-first", store, tmp / "acc", tmp / "state")
        resumed = run_phase("accelerate-resume", store, tmp / "acc", tmp / "state")
        rows.append({**resumed, "save_s": saved["save_s"]})
        rows.append(run_phase("accelerate-resume-without-rng", store, tmp / "acc", tmp / "state"))
        saved = run_phase("own-first", store, tmp / "own", tmp / "none")
        resumed = run_phase("own-resume", store, tmp / "own", tmp / "none")
        rows.append({**resumed, "save_s": saved["save_s"]})
    reference = rows[0]
    print(f"{'run':<32} {'policy digest':<18} {'EMA digest':<18} {'identical':<10} save s")
    for r in rows:
        same = r["policy"] == reference["policy"] and r["ema"] == reference["ema"]
        save = f"{r['save_s']:.2f}" if "save_s" in r else "-"
        print(f"{r['mode']:<32} {r['policy'][:16]:<18} {r['ema'][:16]:<18} {str(same):<10} {save}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--phase":
        print(json.dumps(phase(*sys.argv[2:6])))
    else:
        main()
