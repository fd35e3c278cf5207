"""`gelfusion render`: an mp4 of one scripted-expert episode, wrist camera and both gel pads side by side.

For a person to look at what the demonstrations (and the sensor) show: each frame is the wrist
image, the left and right GelSight images (nearest-neighbour upscaled, so pixels stay visible) and
a strip with the step, the privileged force/progress numbers of `info` and, at the end, the outcome.
"""

from __future__ import annotations

import argparse

from gelfusion.commands._args import non_negative_int, output_path, positive_int


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task", required=True, choices=["wipe", "insertion", "chip_pick"], help="simulated task"
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="episode seed: reset(seed) samples the scenario",
    )
    p.add_argument("--out", required=True, type=output_path, help="output video (.mp4)")
    p.add_argument(
        "--test-index",
        type=non_negative_int,
        default=None,
        help="play test scenario i instead of a seeded one",
    )
    p.add_argument(
        "--size", choices=["small", "paper"], default="small", help="image sizes (small: 96/64 px)"
    )
    p.add_argument(
        "--height", type=positive_int, default=256, help="panel height in the video (px)"
    )
    p.add_argument(
        "--vision-contact",
        action="store_true",
        help="expert with the vision-estimated contact instead of privileged touch",
    )


def info_lines(info: dict, limit: int = 6) -> list[str]:
    """The scalar numbers of `info` worth showing (forces, progress), formatted."""
    import numpy as np

    lines = [f"step {info.get('step', 0)}"]
    for k, v in info.items():
        if k in ("step", "success", "failure_mode") or len(lines) > limit:
            continue
        if isinstance(v, (bool, np.bool_)):
            continue
        if isinstance(v, (int, float, np.integer, np.floating)):
            lines.append(f"{k} {float(v):.3g}")
    if "success" in info:
        lines.append("SUCCESS" if info["success"] else f"FAIL: {info.get('failure_mode')}")
    return lines


def run(args) -> int:
    from gelfusion import schema
    from gelfusion.errors import ConfigError
    from gelfusion.sim import get_task, make_env
    from gelfusion.video import VideoWriter, text_strip, tile_panel

    if args.out.suffix.lower() != ".mp4":
        raise ConfigError(f"--out {args.out}: expected a .mp4 file name")
    spec = get_task(args.task)
    options = None
    if args.test_index is not None:
        scenarios = spec.test_scenarios()
        if not 0 <= args.test_index < len(scenarios):
            raise ConfigError(
                f"--test-index {args.test_index}: {args.task} has test scenarios 0..{len(scenarios) - 1}"
            )
        options = {"scenario": scenarios[args.test_index]}
    env = make_env(args.task, size=args.size)
    expert = spec.expert_factory()(privileged_contact=not args.vision_contact, seed=args.seed)
    labels = ["wrist", "gel left", "gel right"]
    try:
        obs, info = env.reset(seed=args.seed, options=options)
        expert.reset(env)
        with VideoWriter(args.out, fps=int(env.unwrapped.config.control_hz)) as video:
            while True:
                images = [obs[schema.CAMERA], obs[schema.GEL_LEFT], obs[schema.GEL_RIGHT]]
                panel = tile_panel(images, height=args.height, labels=labels)
                video.write(
                    tile_panel([panel, text_strip(info_lines(info), args.height)], args.height)
                )
                obs, _, terminated, truncated, info = env.step(expert.act(obs, info))
                if terminated or truncated:
                    images = [obs[schema.CAMERA], obs[schema.GEL_LEFT], obs[schema.GEL_RIGHT]]
                    panel = tile_panel(images, height=args.height, labels=labels)
                    last = tile_panel(
                        [panel, text_strip(info_lines(info), args.height)], args.height
                    )
                    for _ in range(
                        int(env.unwrapped.config.control_hz)
                    ):  # hold the outcome for a second
                        video.write(last)
                    break
    finally:
        env.close()
    outcome = "success" if info.get("success") else f"failure ({info.get('failure_mode')})"
    print(f"{args.out}: {info.get('step', 0)} steps, {outcome}")
    return 0
