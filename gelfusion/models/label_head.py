"""The pretraining label head: what a pretrained wrist encoder's features say in the labels' units.

`gelfusion pretrain` regresses the task's privileged vision labels (e.g. the peg's tip and the
target hole in the TCP frame, `gelfusion.sim.tasks.<task>.labels`) from one wrist frame's features
through a small MLP, on standardised and (for positions) companded targets. `LabelHead` is that MLP
with the standardisation and the companding undone, so its output reads in metres (or the label's
unit): the encoder's own estimate of the scene, for probes and for heads that consume estimates
rather than features. It travels in the encoder file (`gelfusion.models.encoder_file`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from gelfusion.models.normalizer import symexp


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """LayerNorm -> Linear -> GELU -> Linear: the pretraining heads' shape."""
    return nn.Sequential(
        nn.LayerNorm(in_dim), nn.Linear(in_dim, hidden), nn.GELU(), nn.Linear(hidden, out_dim)
    )


class LabelHead(nn.Module):
    """(..., frame_dim) wrist features -> (..., V) labels in their units (metres, flags)."""

    def __init__(
        self,
        in_dim: int,
        hidden: int,
        labels: Sequence[tuple[str, str]],
        symlog_scale: float = 0.0,
    ):
        super().__init__()
        self.labels = [(str(n), str(u)) for n, u in labels]
        self.in_dim, self.hidden, self.symlog_scale = int(in_dim), int(hidden), float(symlog_scale)
        self.mlp = mlp(in_dim, hidden, len(self.labels))
        # the standardisation of the (companded) training labels, undone on the way out
        self.register_buffer("mean", torch.zeros(len(self.labels)))
        self.register_buffer("std", torch.ones(len(self.labels)))
        metres = torch.tensor([u == "m" for _, u in self.labels])
        self.register_buffer("metres", metres, persistent=False)

    @property
    def names(self) -> list[str]:
        return [n for n, _ in self.labels]

    def index(self, name: str) -> int:
        """The column of label `name`; ValueError naming the labels there are."""
        if name not in self.names:
            raise ValueError(f"label {name!r} not in the head's labels {self.names}")
        return self.names.index(name)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        y = self.mlp(features) * self.std + self.mean  # (..., V) companded units
        if self.symlog_scale > 0 and bool(self.metres.any()):
            y = torch.where(self.metres, symexp(y, self.symlog_scale), y)
        return y

    def spec(self) -> dict:
        """What rebuilds the module around its tensors (the encoder file's metadata)."""
        return {
            "in_dim": self.in_dim,
            "hidden": self.hidden,
            "labels": [list(x) for x in self.labels],
            "symlog_scale": self.symlog_scale,
        }

    @classmethod
    def from_spec(cls, spec: dict) -> LabelHead:
        return cls(spec["in_dim"], spec["hidden"], spec["labels"], spec.get("symlog_scale", 0.0))
