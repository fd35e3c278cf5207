"""Fast inference for a trained GelFusionPolicy without changing what it computes.

- `FrameFeatureCache`: with T_o = 2 the newest frame is the only new one; a frame whose pixels are
  bit-identical to one of the previous call's frames reuses its features (exact in eval mode, where
  nothing is random; cleared by `policy.reset()`).
- `FilmCache`: each residual block's FiLM is Linear(Mish([step; cond])), which splits into a step
  part (fixed per timestep: computed once, ever) and a condition part (once per call instead of
  once per denoising step); in the paper UNet these Linears are ~45 % of the weights.
- bf16 weights for the encoders, the fusion and the UNet (the UNet is memory-bound at batch 1, so
  halving the bytes read per denoising step is what pays); scheduler arithmetic stays fp32.
- optional `torch.compile` of the UNet (CUDA: mode 'reduce-overhead', i.e. CUDA graphs).
"""

from __future__ import annotations

import time

import torch
import torch.nn.functional as F
from einops import rearrange
from torch import nn

PRECISIONS = ("auto", "fp32", "bf16", "fp16")


class FrameFeatureCache:
    """Per image stream, the previous call's frames (pixels) and their per-frame features."""

    def __init__(self):
        self.entries: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {}
        self.hits = 0
        self.misses = 0

    def clear(self) -> None:
        self.entries.clear()

    def encode(self, key: str, images: torch.Tensor, encode_fn) -> torch.Tensor:
        """(B, T, 3, H, W) -> (B, T, d), encoding only frames not seen in the previous call."""
        b, t = images.shape[:2]
        previous = self.entries.get(key, [])
        features: list[torch.Tensor | None] = [None] * t
        for i in range(t):
            frame = images[:, i]
            for pixels, feature in previous:
                if pixels.shape == frame.shape and torch.equal(pixels, frame):
                    features[i] = feature
                    break
        missing = [i for i, f in enumerate(features) if f is None]
        self.hits += t - len(missing)
        self.misses += len(missing)
        if missing:
            new = encode_fn(rearrange(images[:, missing], "b t c h w -> (b t) c h w"))
            new = rearrange(new, "(b t) d -> b t d", b=b)
            for j, i in enumerate(missing):
                features[i] = new[:, j]
        # clone: the caller may reuse its observation buffer in place
        self.entries[key] = [(images[:, i].clone(), features[i]) for i in range(t)]
        return torch.stack(features, dim=1)


class FilmCache:
    """FiLM vectors of a ConditionalUnet1D: W [mish(step); mish(cond)] + b, split in two parts."""

    def __init__(self, unet):
        self.unet = unet
        n_step = unet.step_encoder[-1].out_features
        linears = [block.film[1] for block in unet.residual_blocks()]
        self.step_weights = [lin.weight[:, :n_step].contiguous() for lin in linears]
        self.cond_weights = [lin.weight[:, n_step:].contiguous() for lin in linears]
        self.biases = [lin.bias for lin in linears]
        self.step_parts: dict[int, list[torch.Tensor]] = {}

    def condition_parts(self, cond: torch.Tensor) -> list[torch.Tensor]:
        """(B, global_cond_dim) -> per block (B, 2C): once per predict_action call."""
        g = F.mish(cond)
        return [F.linear(g, w, b) for w, b in zip(self.cond_weights, self.biases)]

    def films(self, timestep: torch.Tensor, condition_parts: list[torch.Tensor]):
        """Per block FiLM vectors at `timestep` (step parts cached by the integer step)."""
        key = int(timestep)
        if key not in self.step_parts:
            dtype = self.cond_weights[0].dtype
            s = F.mish(self.unet.step_features(timestep, 1, dtype))  # (1, step_embed_dim)
            self.step_parts[key] = [F.linear(s, w) for w in self.step_weights]
        return [c + s for c, s in zip(condition_parts, self.step_parts[key])]


class MatmulConv1d(nn.Module):
    """A Conv1d as unfold + one GEMM with a pre-laid-out weight (C_in * k, C_out).

    At batch 1 and T <= 16 the UNet's convolutions are weight-bandwidth-bound; oneDNN's conv path
    re-lays out the weight each call, the GEMM reads it once (1.5-1.8x faster per conv, measured).
    """

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        self.kernel, self.stride, self.padding = (
            conv.kernel_size[0],
            conv.stride[0],
            conv.padding[0],
        )
        weight = conv.weight.detach().flatten(1).t().contiguous()  # (C_in * k, C_out)
        self.register_buffer("weight", weight)
        self.register_buffer("bias", conv.bias.detach().clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # (B, C_in, T) -> (B, C_in, T', k) -> (B * T', C_in * k) -> (B * T', C_out) -> (B, C_out, T')
        b = x.shape[0]
        cols = F.pad(x, (self.padding, self.padding)).unfold(-1, self.kernel, self.stride)
        cols = cols.transpose(1, 2).reshape(-1, self.weight.shape[0])
        out = torch.addmm(self.bias, cols, self.weight)
        return out.view(b, -1, out.shape[-1]).transpose(1, 2)


def convs_as_matmuls(module: nn.Module) -> nn.Module:
    """Replace every plain Conv1d (no dilation, groups 1, zero padding) below `module`, in place."""
    for name, child in module.named_children():
        plain = isinstance(child, nn.Conv1d) and not isinstance(child, nn.ConvTranspose1d)
        if plain and child.groups == 1 and child.dilation == (1,) and child.padding_mode == "zeros":
            setattr(module, name, MatmulConv1d(child))
        else:
            convs_as_matmuls(child)
    return module


DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def _median_ms(fn, reps: int = 3) -> float:
    with torch.no_grad():
        fn()  # warm-up (oneDNN primitive creation)
        times = []
        for _ in range(reps):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    return 1000 * sorted(times)[reps // 2]


def pick_precision(modules: list[nn.Module], probe, device: torch.device) -> str:
    """'auto' for one network: bf16/fp16 on GPUs; on CPU whichever of fp32/bf16 runs faster here.

    Measured on a 2-core AMX Xeon: ViT-B/16 3x faster in bf16; the small encoders and the batch-1
    UNet GEMMs not faster (the weights are read once either way).
    """
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return "fp32"
    timings = {}
    for precision in ("fp32", "bf16"):
        for module in modules:
            module.to(DTYPES[precision])
        timings[precision] = _median_ms(lambda p=precision: probe(DTYPES[p]))
    return min(timings, key=timings.get)


def optimize_for_inference(
    policy, precision: str = "auto", cache_frames: bool = True, compile: bool = False
):
    """Turn a policy into its fast inference form, in place (call on a copy to keep the original).

    `precision`: 'fp32' | 'bf16' | 'fp16' for every network, or 'auto': chosen per network
    (wrist encoder; tactile encoders + fusion; UNet) by timing both on this device.
    """
    from gelfusion.errors import ConfigError

    if precision not in PRECISIONS:
        raise ConfigError(f"precision={precision!r} must be one of {', '.join(PRECISIONS)}")
    device = next(policy.parameters()).device
    policy.eval()
    c = policy.config
    convs_as_matmuls(policy.unet)

    def rand(*shape, dtype):
        return torch.rand(*shape, device=device, dtype=dtype)

    step = torch.zeros((), dtype=torch.long, device=device)
    groups = {
        "vision": (
            [policy.vision],
            lambda dt: policy.vision.encode_frames(rand(1, 3, *c.camera_shape, dtype=dt)),
        )
    }
    if policy.fusion is not None:
        groups["tactile"] = (
            [policy.tactile_left, policy.tactile_right, policy.fusion],
            lambda dt: policy.tactile_left.encode_frames(rand(1, 3, *c.tactile_shape, dtype=dt)),
        )
    groups["unet"] = (
        [policy.unet],
        lambda dt: policy.unet(
            rand(1, c.action_horizon, 10, dtype=dt), step, rand(1, policy.cond_dim, dtype=dt)
        ),
    )
    chosen = {}
    for name, (modules, probe) in groups.items():
        choice = precision if precision != "auto" else pick_precision(modules, probe, device)
        for module in modules:
            module.to(DTYPES[choice])
        chosen[name] = choice
    if policy.fusion is not None:
        # oneDNN's convolutions run NHWC natively: the ResNet tactile encoders in channels_last
        # measured 25-30% faster per 224 px frame in bf16 (64-68 ms -> 46-49 ms, 1 thread).
        for encoder in (policy.tactile_left, policy.tactile_right):
            if any(isinstance(m, nn.Conv2d) for m in encoder.modules()):
                encoder.to(memory_format=torch.channels_last)
    policy.frame_cache = FrameFeatureCache() if cache_frames else None
    policy.film_cache = FilmCache(policy.unet)
    policy.unet_forward = policy.unet.forward_film
    if compile:
        mode = "reduce-overhead" if device.type == "cuda" else None
        policy.unet_forward = torch.compile(policy.unet.forward_film, mode=mode, dynamic=False)
    policy.inference_precision = "/".join(f"{k}:{v}" for k, v in chosen.items())
    return policy
