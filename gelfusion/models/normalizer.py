"""Per-key affine normalisation fitted on data: range -> [-1, 1], or identity (6D rotations).

x_norm = x * scale + offset per dimension. A constant dimension (range below `eps`) keeps scale 1
and is centred at 0 instead of dividing by ~0. Stored as buffers, so it saves with the model.
"""

from __future__ import annotations

import torch
from torch import nn

from gelfusion.errors import CheckpointError


class Normalizer(nn.Module):
    """A dict of named affine maps over the last axis."""

    def __init__(self, dims: dict[str, int]):
        super().__init__()
        self.keys = list(dims)
        for key, d in dims.items():
            self.register_buffer(f"{key}__scale", torch.ones(d))
            self.register_buffer(f"{key}__offset", torch.zeros(d))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def _params(self, key: str) -> tuple[torch.Tensor, torch.Tensor]:
        return getattr(self, f"{key}__scale"), getattr(self, f"{key}__offset")

    @torch.no_grad()
    def fit(
        self,
        key: str,
        data: torch.Tensor,
        identity: slice | None = None,
        eps: float = 1e-4,
        constant_span: float | None = None,
    ):
        """Fit `key` on data (..., d): min/max per dimension -> [-1, 1]; `identity` dims untouched.

        A dimension whose span is under `eps` (a gripper that never moves) cannot be divided by
        its span. By default it is only shifted to 0 (scale 1), which is right for inputs. For
        outputs pass `constant_span`: [c - span/2, c + span/2] then maps to [-1, 1], so the
        sampler's clip to [-1, 1] keeps the value within span/2 of the constant. Otherwise any
        error of the denoised sample would come out in real units (metres of gripper width).
        """
        scale, offset = self._params(key)
        flat = data.reshape(-1, data.shape[-1]).double()
        lo, hi = flat.min(0).values, flat.max(0).values
        span = hi - lo
        constant = span < eps
        if constant_span is None:
            const_scale, const_offset = torch.ones_like(span), -lo
        else:
            const_scale = torch.full_like(span, 2.0 / constant_span)
            const_offset = -(lo + hi) / 2 * const_scale
        new_scale = torch.where(constant, const_scale, 2.0 / span.clamp_min(eps))
        new_offset = torch.where(constant, const_offset, -1.0 - lo * new_scale)
        if identity is not None:
            new_scale[identity] = 1.0
            new_offset[identity] = 0.0
        scale.copy_(new_scale.float())
        offset.copy_(new_offset.float())

    def mark_fitted(self) -> None:
        self.fitted.fill_(True)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._params(key)
        return x * scale + offset

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._params(key)
        return (x - offset) / scale

    def check_fitted(self) -> None:
        if not bool(self.fitted):
            raise CheckpointError(
                "the policy's normaliser was never fitted: call fit_normalizer(dataset."
                "get_lowdim_batch()) before training, or load a trained checkpoint"
            )


def symlog(x: torch.Tensor, scale: float) -> torch.Tensor:
    """scale * sign(x) * log(1 + |x| / scale): linear within ~scale of 0, logarithmic beyond;
    the identity for scale 0. Its slope is 1 at 0, so small values keep their units."""
    if scale <= 0:
        return x
    return torch.sign(x) * scale * torch.log1p(x.abs() / scale)


def symexp(y: torch.Tensor, scale: float) -> torch.Tensor:
    """The inverse of `symlog` (for any finite y)."""
    if scale <= 0:
        return y
    return torch.sign(y) * scale * torch.expm1(y.abs() / scale)
