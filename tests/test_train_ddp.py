"""Two-process DDP on CPU (gloo, torchrun): both replicas hold identical weights after training."""

from __future__ import annotations

import json
import sys

from test_train import make_store, run_subprocess, train_args


def test_two_process_ddp_keeps_replicas_identical(tmp_path):
    store = make_store(tmp_path / "tiny.zarr")
    run = tmp_path / "ddp"
    args = train_args(store, run, "--steps", "3")
    # torchrun --standalone picks a free port; each process gets 3 of the 6 windows of a step
    proc = run_subprocess(
        args,
        launcher=[
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            "-m",
            "gelfusion",
        ],
    )
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    digests = next(x["replica_digests"] for x in lines if "replica_digests" in x)
    assert len(digests) == 2 and digests[0] == digests[1]
    assert "on 2 x cpu" in out  # really two processes, not one
