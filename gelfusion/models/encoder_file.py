"""Pretrained encoder files: a wrist encoder and a GelSight trunk in one `.safetensors`.

`gelfusion pretrain` writes one per task; a preset loads it with `policy.encoders=<file>` (and
`policy.freeze_encoders=true` to train only the fusion and the UNet on cached features). The file
holds the tensors `vision.<name>` (a `VisionEncoder`'s state) and `tactile.<name>` (one tactile
trunk, loaded into both the left and the right encoder) and, as safetensors metadata, the encoder
configs and image shapes it was trained for, so a mismatching preset is a one-line error, not a
silent partial load. Files written since the label head was kept also hold `vision_head.<name>`
(the pretraining `LabelHead`, its shape in the metadata's `vision_head`): `read_label_head`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from gelfusion.config import PolicyConfig, to_dict
from gelfusion.errors import CheckpointError
from gelfusion.io import atomic_path
from gelfusion.models.label_head import LabelHead

FORMAT = "gelfusion-encoders/1"
VISION, TACTILE, VISION_HEAD = "vision.", "tactile.", "vision_head."


def encoder_signature(config: PolicyConfig, with_tactile: bool = True) -> dict[str, Any]:
    """What must match between a file and a policy: encoder configs and image shapes."""
    sig = {"vision": to_dict(config.vision), "camera_shape": list(config.camera_shape)}
    if with_tactile:
        sig["tactile"] = to_dict(config.tactile)
        sig["tactile_shape"] = list(config.tactile_shape)
    return sig


def _architecture(section: dict) -> dict:
    """An encoder config without its weight-source fields (pretrained/weights do not change shapes)."""
    out = {k: v for k, v in section.items() if k not in ("pretrained", "weights")}
    if isinstance(out.get("vit"), dict):
        out["vit"] = _architecture(out["vit"])
    return out


def save_encoders(
    path: str | Path,
    vision: nn.Module,
    tactile: nn.Module,
    config: PolicyConfig,
    report: dict[str, Any] | None = None,
    label_head: LabelHead | None = None,
) -> Path:
    """Write `vision` (a VisionEncoder) and `tactile` (a tactile trunk) with their configs, and the
    pretraining `label_head` where given, atomically."""
    from safetensors.torch import save_file

    parts = [(VISION, vision), (TACTILE, tactile)]
    if label_head is not None:
        parts.append((VISION_HEAD, label_head))
    tensors = {
        prefix + k: v.detach().cpu().contiguous()
        for prefix, module in parts
        for k, v in module.state_dict().items()
    }
    metadata = {
        "format": FORMAT,
        "signature": json.dumps(encoder_signature(config)),
        "report": json.dumps(report or {}),
    }
    if label_head is not None:
        metadata["vision_head"] = json.dumps(label_head.spec())
    path = Path(path)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)
    return path


def read_encoders(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any], dict]:
    """-> (tensors, signature, report) of an encoder file; CheckpointError naming what is wrong."""
    from safetensors import safe_open

    file = Path(path).expanduser()
    if not file.is_file():
        raise CheckpointError(
            f"{file}: encoder file not found (make one with `gelfusion pretrain`)"
        )
    try:
        with safe_open(str(file), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not a dict
    except Exception as e:  # noqa: BLE001 - any header/IO failure is a damaged file
        raise CheckpointError(f"{file}: not a safetensors file ({type(e).__name__})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{file}: format {meta.get('format')!r}, expected {FORMAT!r} (a `gelfusion pretrain` file)"
        )
    try:
        signature = json.loads(meta["signature"])
        report = json.loads(meta.get("report", "{}"))
    except (KeyError, json.JSONDecodeError):
        raise CheckpointError(f"{file}: damaged metadata (no readable 'signature')") from None
    return tensors, signature, report


def read_label_head(path: str | Path) -> LabelHead:
    """The wrist encoder's pretraining label head from an encoder file (eval mode); CheckpointError
    for a file without one."""
    from safetensors import safe_open

    file = Path(path).expanduser()
    tensors, _, _ = read_encoders(file)
    with safe_open(str(file), framework="pt") as f:
        spec = (f.metadata() or {}).get("vision_head")
    if spec is None:
        raise CheckpointError(
            f"{file}: no vision label head (written before `gelfusion pretrain` kept it; pretrain again)"
        )
    try:
        head = LabelHead.from_spec(json.loads(spec))
    except (KeyError, TypeError, ValueError, json.JSONDecodeError):
        raise CheckpointError(f"{file}: damaged metadata 'vision_head'") from None
    state = {k[len(VISION_HEAD) :]: v for k, v in tensors.items() if k.startswith(VISION_HEAD)}
    missing, unexpected = head.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"{file}: vision_head weights do not fit its metadata "
            f"(missing {list(missing)[:3]}, unexpected {list(unexpected)[:3]})"
        )
    return head.eval()


def _check_match(file: Path, saved: dict, wanted: dict) -> None:
    for key, value in wanted.items():
        got = saved.get(key)
        if isinstance(value, dict):
            value, got = _architecture(value), _architecture(got or {})
        if got != value:
            diff = key
            if isinstance(value, dict) and isinstance(got, dict):
                names = [k for k in value if value.get(k) != got.get(k)]
                diff = f"{key}.{names[0]}" if names else key
                a, b = got.get(names[0]) if names else got, value.get(names[0]) if names else value
            else:
                a, b = got, value
            raise CheckpointError(f"{file}: trained for {diff}={a!r}, the policy has {b!r}")


def load_encoders(policy: nn.Module, path: str | Path) -> dict:
    """Load a file into `policy.vision` and both tactile trunks (where the policy has them).

    Returns the file's report. The file must have been trained for the same encoder
    architectures and image shapes; the tactile part is skipped for a vision-only policy.
    """
    file = Path(path).expanduser()
    tensors, signature, report = read_encoders(file)
    with_tactile = getattr(policy, "fusion", None) is not None
    _check_match(file, signature, encoder_signature(policy.config, with_tactile))
    parts = [(VISION, [policy.vision])]
    if with_tactile:
        parts.append((TACTILE, [policy.tactile_left.frames, policy.tactile_right.frames]))
    for prefix, modules in parts:
        state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
        for module in modules:
            missing, unexpected = module.load_state_dict(state, strict=False)
            if missing or unexpected:
                raise CheckpointError(
                    f"{file}: {prefix[:-1]} weights do not fit the policy "
                    f"(missing {list(missing)[:3]}, unexpected {list(unexpected)[:3]})"
                )
    return report
