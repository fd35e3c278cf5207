"""`gelfusion model-summary`: parameter counts per module, condition size and I/O shapes of a preset."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", default="gelfusion", help="variant name (default: gelfusion)")
    parser.add_argument("--size", default="paper", choices=("paper", "small"), help="network size")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object instead of a table"
    )
    parser.add_argument(
        "overrides",
        nargs="*",
        metavar="FIELD=VALUE",
        help="config overrides, e.g. policy.unet.down_dims=[64,128,256]",
    )
    parser.epilog = (
        "Builds the network without downloading weights. Example: gelfusion model-summary "
        "--preset tactile_vit --size small --json"
    )


def summarize(policy) -> dict:
    """Parameter counts per module, the condition dimension and the per-sample I/O shapes."""

    def count(module) -> int:
        return sum(p.numel() for p in module.parameters()) if module is not None else 0

    modules = {"vision_encoder": count(policy.vision)}
    if policy.fusion is not None:
        modules["tactile_encoder_left"] = count(policy.tactile_left)
        modules["tactile_encoder_right"] = count(policy.tactile_right)
    modules["fusion"] = count(policy.fusion)
    modules["unet"] = count(policy.unet)
    c = policy.config
    return {
        "total_params": count(policy),
        "modules": modules,
        "cond_dim": policy.cond_dim,
        "cond_parts": {
            "fusion": policy.cond_dim
            - policy.dynamic_dim
            - policy.contact_dim
            - policy.proprio_dim,
            "dynamic": policy.dynamic_dim,
            "contact": policy.contact_dim,
            "proprio": policy.proprio_dim,
        },
        "visual_feature_dim": policy.feature_dim,
        "obs_shapes": {k: list(v) for k, v in policy.expected_shapes().items()},
        "action_shape": [c.action_horizon, 10],
        "action_mode": c.action_mode,
        "action_height": c.action_height if c.action_mode == "relative" else "absolute",
        "action_rotation": c.action_rotation if c.action_mode == "relative" else "absolute",
        "proprio_mode": c.proprio_mode or c.action_mode,
    }


def run(args) -> int:
    from gelfusion.config import load_preset
    from gelfusion.models.policy import GelFusionPolicy

    config = load_preset(args.preset, args.size, args.overrides)
    summary = {
        "preset": config.preset,
        "size": config.size,
        **summarize(GelFusionPolicy(config.policy, load_pretrained=False)),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"{config.preset} ({config.size}): {config.description}")
    print(f"{'module':<24}{'parameters':>14}")
    for name, n in summary["modules"].items():
        print(f"{name:<24}{n:>14,}")
    print(f"{'total':<24}{summary['total_params']:>14,}")
    parts = ", ".join(f"{k} {v}" for k, v in summary["cond_parts"].items())
    print(f"condition dim {summary['cond_dim']} ({parts}); F_v dim {summary['visual_feature_dim']}")
    for key, shape in summary["obs_shapes"].items():
        print(f"obs {key:<28} (B, {', '.join(map(str, shape))})")
    print(f"proprioception {summary['proprio_mode']}")
    mode = config.policy.action_mode
    if mode == "relative":
        world = [k for k in ("height", "rotation") if summary[f"action_{k}"] == "absolute"]
        mode = ", world ".join(["relative", *world]) if world else mode
    print(f"action ({mode}) (B, {summary['action_shape'][0]}, 10)")
    return 0
