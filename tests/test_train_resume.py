"""A run killed with SIGKILL at a random moment and resumed ends with exactly the weights of an
uninterrupted run with the same seed (bit-identical on CPU)."""

from __future__ import annotations

import json
import random
import signal
import time

import torch
from test_train import final_state, make_store, run_subprocess, train_args

# 4 episodes x 10 frames, 1 held out: 30 training windows = 5 steps of 6 per epoch; 2 epochs, so
# the kill can land before, inside or after the first validation and epoch boundary.
FLAGS = ("--epochs", "2")
OVERRIDES = ["train.checkpoint_every_steps=1"]


def _latest_step(run) -> int:
    try:
        return json.loads((run / "checkpoints/latest/meta.json").read_text())["step"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return -1


def _finish(proc) -> str:
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-2000:]
    return out


def test_resume_after_sigkill_reaches_bit_identical_weights(tmp_path):
    store = make_store(tmp_path / "tiny.zarr")
    straight_dir, killed_dir = tmp_path / "straight", tmp_path / "killed"
    straight = run_subprocess(train_args(store, straight_dir, *FLAGS, overrides=OVERRIDES))
    killed = run_subprocess(train_args(store, killed_dir, *FLAGS, overrides=OVERRIDES))
    kill_after, delay = random.randint(1, 8), random.uniform(0.0, 0.4)
    deadline = time.time() + 240
    while (
        _latest_step(killed_dir) < kill_after and killed.poll() is None and time.time() < deadline
    ):
        time.sleep(0.02)
    time.sleep(delay)  # anywhere inside the next step, checkpoint write or validation
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    where = f"killed after checkpoint {_latest_step(killed_dir)} (+{delay:.2f} s)"
    assert killed.returncode == -signal.SIGKILL, f"the run finished before the kill ({where})"
    resumed = run_subprocess(train_args(store, killed_dir, *FLAGS, "--resume", overrides=OVERRIDES))
    _finish(straight)
    _finish(resumed)

    a, b = final_state(straight_dir), final_state(killed_dir)
    for part in ("policy", "ema"):
        sa, sb = (a[part], b[part]) if part == "policy" else (a[part]["model"], b[part]["model"])
        for name in sa:
            assert torch.equal(sa[name], sb[name]), f"{part}.{name} differs; {where}"
    for pa, pb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert all(torch.equal(pa[k], pb[k]) for k in pa), where
    val = [
        [
            x["val/loss"]
            for x in map(json.loads, (d / "metrics.jsonl").read_text().splitlines())
            if "val/loss" in x
        ]
        for d in (straight_dir, killed_dir)
    ]
    assert val[0] == val[1] and len(val[0]) == 2, where
