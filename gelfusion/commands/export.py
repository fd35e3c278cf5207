"""`gelfusion export STORE --to lerobot --out DIR`: an episode store as a LeRobot dataset (v3.0).

Written by LeRobot's own `LeRobotDataset` writer (the `lerobot` extra, Python >= 3.12), with
lossless PNG images unless `--video` asks for AV1 MP4. LeRobot loads here, on use, so the other
commands and `--help` work without it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gelfusion.errors import GelfusionError


class LeRobotMissingError(GelfusionError):
    """The `lerobot` extra is not installed (or cannot be on this Python)."""


def load_lerobot_bridge():
    """gelfusion.data.lerobot, or a one-line error naming the extra and the Python it needs."""
    try:
        from gelfusion.data import lerobot as bridge
    except ImportError as e:
        missing = getattr(e, "name", None) or str(e)
        where = f"Python {sys.version_info.major}.{sys.version_info.minor}"
        raise LeRobotMissingError(
            f"LeRobot cannot be imported ({missing} is missing): install the 'lerobot' extra, "
            f"pip install 'gelfusion[lerobot]', which needs Python >= 3.12 (this is {where})"
        ) from None
    return bridge


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("store", type=Path, help="episode store (zarr directory or .zip)")
    p.add_argument(
        "--to", required=True, choices=["lerobot"], help="target format (LeRobotDataset v3.0)"
    )
    p.add_argument("--out", required=True, type=Path, help="new dataset folder (must not exist)")
    p.add_argument(
        "--repo-id", default=None, help="dataset name in info.json (default local/<store name>)"
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="images as AV1 MP4 (small, lossy: F_dyn changes, see results/lerobot_video.md) "
        "instead of lossless PNG",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate when the store has no timestamps (default: from the timestamps)",
    )
    p.epilog = (
        "Keys: camera0_rgb, gel_left_rgb, gel_right_rgb -> observation.images.{wrist,gel_left,"
        "gel_right}; eef pos + axis-angle + gripper width -> observation.state (7); action (10) "
        "-> action; other streams -> gelfusion.<key>. Example: gelfusion export data/wipe.zarr "
        "--to lerobot --out data/wipe_lerobot"
    )


def run(args: argparse.Namespace) -> int:
    bridge = load_lerobot_bridge()
    report = bridge.export_store(
        args.store, args.out, repo_id=args.repo_id, video=args.video, fps=args.fps
    )
    kind = "AV1 video" if report.video else "PNG (lossless)"
    print(
        f"wrote {report.out}: {report.episodes} episodes, {report.frames} frames at {report.fps} fps, "
        f"images as {kind}"
    )
    print("features     " + ", ".join(report.features))
    if report.derived_action:
        print(
            "note         the store has no action key: actions derived from the next frame's pose"
        )
    return 0
