"""`gelfusion deploy --policy DIR --rig RIG`: run a trained policy in the real-time loop, safely."""

from __future__ import annotations

import argparse
import json

from gelfusion.commands._args import (
    non_negative_float,
    non_negative_int,
    output_path,
    positive_float,
    positive_int,
    torch_device,
)

EPILOG = """\
examples:
  gelfusion deploy --policy runs/wipe/policy --rig sim --seconds 20
  gelfusion deploy --policy runs/wipe/policy --rig fr5_gelsight --temporal-ensemble 0.1
  gelfusion deploy --policy runs/wipe/policy --rig sim --json deploy_report.json

The same code path for the simulated rig and hardware: synchronised observations (rig file), the
policy in its own thread, chunks time-stamped from their observation, past actions dropped,
exec-latency compensation, optional temporal ensembling, interpolation to the control rate, and
the safety layer (workspace box, speed, gripper limits, watchdog) between the runner and the
robot. Ctrl-C is an emergency stop. Reports loop rate, inference latency, missed deadlines.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("--policy", required=True, help="directory written by save_pretrained")
    parser.add_argument("--rig", required=True, help="rig YAML, or a built-in rig name (sim)")
    parser.add_argument(
        "--seconds", type=positive_float, default=10.0, help="run time (default 10)"
    )
    ensemble = parser.add_mutually_exclusive_group()
    ensemble.add_argument(
        "--temporal-ensemble",
        type=non_negative_float,
        default=None,
        metavar="DECAY",
        help="ACT's temporal ensembling of the overlapping chunks, weights exp(-DECAY * k), as"
        " `gelfusion eval --temporal-ensemble` (default: the rig's runner setting)",
    )
    ensemble.add_argument(
        "--ensemble",
        action="store_true",
        help="temporal ensembling with the rig's runner.ensemble_decay",
    )
    parser.add_argument(
        "--inference-steps",
        type=positive_int,
        default=None,
        help="denoising steps (default: the policy's)",
    )
    parser.add_argument(
        "--device",
        default="cpu",
        type=torch_device,
        help="torch device for the policy (default cpu)",
    )
    parser.add_argument("--seed", type=non_negative_int, default=0, help="diffusion noise seed")
    parser.add_argument(
        "--json", default=None, type=output_path, help="also write the report to this JSON file"
    )


class _PolicyCall:
    """Binds the deploy options (noise generator, denoising steps, device) to predict_action."""

    def __init__(self, policy, num_inference_steps, seed, device):
        import torch

        self.policy, self.steps, self.device = policy, num_inference_steps, device
        self.generator = torch.Generator(device=device).manual_seed(seed)

    def reset(self) -> None:
        self.policy.reset()

    def predict_action(self, obs):
        obs = {k: v.to(self.device) for k, v in obs.items()}
        return self.policy.predict_action(
            obs, generator=self.generator, num_inference_steps=self.steps
        )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from gelfusion.errors import ConfigError
    from gelfusion.hardware.rig import Rig, load_rig
    from gelfusion.hardware.runner import Runner
    from gelfusion.hardware.safety import SafeRobot
    from gelfusion.hardware.sync import PoseBuffer, Synchronizer
    from gelfusion.models.policy import GelFusionPolicy

    if args.seconds <= 0:
        raise ConfigError(f"--seconds {args.seconds} must be > 0")
    rig_config = load_rig(args.rig)
    policy = GelFusionPolicy.from_pretrained(args.policy, device=args.device).eval()
    saved = json.loads((Path(args.policy) / "config.json").read_text())
    crop = saved.get("data", {}).get("crop_ratio", 0.95)
    cfg = rig_config.runner_config().with_policy(policy, crop_ratio=crop)
    cfg.obs_dt = policy.config.obs_stride / rig_config.rate_hz
    cfg.ensemble = cfg.ensemble or args.ensemble or args.temporal_ensemble is not None
    if args.temporal_ensemble is not None:
        cfg.ensemble_decay = args.temporal_ensemble
    runner_policy = _PolicyCall(policy, args.inference_steps, args.seed, args.device)
    with Rig(rig_config).open() as rig:
        safe = SafeRobot(rig.robot, rig_config.safety_limits())
        sync = Synchronizer(rig.buffers, PoseBuffer(), rig_config.sync_config())
        runner = Runner(runner_policy, safe, sync, cfg)
        try:
            summary = runner.run(args.seconds)  # Ctrl-C inside stops the robot at once
        finally:
            if not safe.stopped:  # hold the final pose
                safe.stop("deploy finished")
        if rig.world is not None:
            summary["sim_world_rate_hz"] = round(rig.world.step_rate(), 1)
    summary = {
        "rig": rig_config.name,
        "policy": str(args.policy),
        "control_hz": cfg.control_hz,
        "temporal_ensemble": cfg.ensemble_decay if cfg.ensemble else None,
        **summary,
    }
    for k, v in summary.items():
        print(f"{k:<28} {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return 0
