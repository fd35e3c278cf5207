"""Training metrics between two log events, and the run's metrics.jsonl."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from gelfusion.io import write_text_atomic

ATTENTION_NAMES = ("W_V", "W_T_left", "W_T_right")  # the paper's [W_V, W_T^l, W_T^r]


class Meter:
    """Sums of the loss and of the fusion weights since the last `flush` (no device sync per step)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.loss, self.attention, self.n, self.tic = None, None, 0, time.time()

    def add(self, loss: torch.Tensor, info: dict) -> None:
        loss = loss.detach().float()
        self.loss = loss if self.loss is None else self.loss + loss
        weights = info.get("attention_weights")  # (3,) batch mean, fusion variants only
        if weights is not None:
            w = weights.detach().float()
            self.attention = w if self.attention is None else self.attention + w
        self.n += 1

    def flush(self, acc, prefix: str, batch_size: int | None = None) -> dict:
        """Means over the interval, averaged over processes (call on every process), then reset."""
        out = {}
        if self.n:
            if self.loss is not None:
                out[f"{prefix}/loss"] = acc.reduce(self.loss / self.n, "mean").item()
            if self.attention is not None:
                mean = acc.reduce(self.attention / self.n, "mean").tolist()
                out.update({f"{prefix}/attention_{k}": v for k, v in zip(ATTENTION_NAMES, mean)})
            if batch_size is not None:
                out[f"{prefix}/samples_per_s"] = self.n * batch_size / (time.time() - self.tic)
        self.reset()
        return out


def append_metrics(path: Path, step: int, values: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps({"step": step, **values}) + "\n")


def truncate_metrics(path: Path, step: int) -> None:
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
    write_text_atomic(path, "".join(keep))
