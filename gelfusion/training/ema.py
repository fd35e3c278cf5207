"""Exponential moving average of a policy's weights, with Diffusion Policy's warm-up schedule."""

from __future__ import annotations

import copy

import torch
from torch import nn


def ema_decay(
    step: int, power: float = 0.75, max_decay: float = 0.9999, inv_gamma: float = 1.0
) -> float:
    """decay = 1 - (1 + step / inv_gamma) ** -power, clipped to [0, max_decay].

    Starts at 0 (the average follows the weights exactly) and rises towards `max_decay`, so early
    noisy weights are forgotten quickly; power 0.75 reaches 0.999 after ~10k steps.
    """
    if step <= 0:
        return 0.0
    decay = 1.0 - (1.0 + step / inv_gamma) ** -power
    return float(min(max(decay, 0.0), max_decay))


class EMA:
    """A frozen copy of `model` whose floating-point parameters track an EMA of the live ones.

    Buffers (e.g. the fitted normaliser) and non-float tensors are copied, not averaged.
    `step` counts updates, so the schedule resumes exactly from a checkpoint.
    """

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power = power
        self.max_decay = max_decay
        self.step = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> float:
        """Blend the live weights in (call once per optimizer step); returns the decay used."""
        decay = ema_decay(self.step, self.power, self.max_decay)
        live = dict(model.named_parameters())
        averaged, targets = [], []
        for name, ema_param in self.model.named_parameters():
            param = live[name].detach()
            if live[name].requires_grad and ema_param.is_floating_point():
                averaged.append(ema_param)
                targets.append(param)
            else:
                ema_param.copy_(param)
        if averaged:  # ema = decay * ema + (1 - decay) * param, one fused call over all tensors
            torch._foreach_lerp_(averaged, targets, 1.0 - decay)
        live_buffers = dict(model.named_buffers())
        for name, ema_buffer in self.model.named_buffers():
            ema_buffer.copy_(live_buffers[name])
        self.step += 1
        return decay

    def state_dict(self) -> dict:
        return {"step": self.step, "model": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.step = int(state["step"])
