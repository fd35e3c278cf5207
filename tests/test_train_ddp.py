"""Two-process DDP on CPU (gloo, torchrun): both replicas hold identical weights after training,
and (slow) a killed two-process run resumes to the weights of a straight one."""

from __future__ import annotations

import json
import sys

import pytest
from test_train import make_store, run_subprocess, train_args

# torchrun --standalone picks a free port; each process gets half of every global batch
LAUNCH = [
    sys.executable,
    "-m",
    "torch.distributed.run",
    "--standalone",
    "--nproc_per_node",
    "2",
    "-m",
    "gelfusion",
]


def test_two_process_ddp_keeps_replicas_identical(tmp_path):
    store = make_store(tmp_path / "tiny.zarr")
    run = tmp_path / "ddp"
    args = train_args(store, run, "--steps", "3")
    proc = run_subprocess(args, launcher=LAUNCH)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    digests = next(x["replica_digests"] for x in lines if "replica_digests" in x)
    assert len(digests) == 2 and digests[0] == digests[1]
    assert "on 2 x cpu" in out  # really two processes, not one


@pytest.mark.slow
def test_two_process_run_killed_and_resumed_matches_a_straight_run(tmp_path):
    import signal
    import time

    import psutil
    import torch
    from test_train import final_state

    store = make_store(tmp_path / "tiny.zarr")
    flags, overrides = ("--epochs", "2"), ["train.checkpoint_every_steps=1"]
    straight = run_subprocess(
        train_args(store, tmp_path / "a", *flags, overrides=overrides), LAUNCH
    )
    killed = run_subprocess(train_args(store, tmp_path / "b", *flags, overrides=overrides), LAUNCH)
    meta = tmp_path / "b/checkpoints/latest/meta.json"
    while killed.poll() is None and not (meta.exists() and '"step": 4' in meta.read_text()):
        time.sleep(0.02)
    for proc in [psutil.Process(killed.pid), *psutil.Process(killed.pid).children(recursive=True)]:
        proc.send_signal(signal.SIGKILL)  # the launcher and both workers
    killed.communicate()
    assert killed.returncode == -signal.SIGKILL, "the run finished before the kill"
    resumed = run_subprocess(
        train_args(store, tmp_path / "b", *flags, "--resume", overrides=overrides), LAUNCH
    )
    for proc in (straight, resumed):
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, out[-3000:]
    a, b = final_state(tmp_path / "a"), final_state(tmp_path / "b")
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    assert all(torch.equal(a["ema"]["model"][k], b["ema"]["model"][k]) for k in a["ema"]["model"])
