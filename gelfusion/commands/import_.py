"""`gelfusion import DIR --from lerobot --out STORE`: a local LeRobot dataset (v3.x) as an episode
store that `gelfusion train` reads.

Read with LeRobot's own `LeRobotDataset`, offline: every file is checked before LeRobot opens the
folder, so a missing one is a one-line error, never a hub download.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gelfusion.commands.export import load_lerobot_bridge


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", type=Path, help="LeRobot dataset folder (meta/info.json inside)")
    p.add_argument("--from", dest="from_", required=True, choices=["lerobot"], help="source format")
    p.add_argument("--out", required=True, type=Path, help="new episode store (must not exist)")
    p.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="LEROBOT_KEY=STORE_KEY",
        help="map a LeRobot feature (or a slice KEY[a:b] of a vector) to a store key; repeatable, "
        "e.g. observation.images.top=camera0_rgb or observation.state[0:3]=robot0_eef_pos",
    )
    p.add_argument(
        "--preset",
        default="gelfusion",
        help="the policy the store is for: the keys it needs must be mapped (default gelfusion; "
        "'none' skips the check)",
    )
    p.epilog = (
        "Datasets written by `gelfusion export` map back by themselves. Example: gelfusion import "
        "data/wipe_lerobot --from lerobot --out data/wipe_back.zarr"
    )


def run(args: argparse.Namespace) -> int:
    bridge = load_lerobot_bridge()
    report = bridge.import_lerobot(
        args.dataset, args.out, maps=args.map, preset=None if args.preset == "none" else args.preset
    )
    print(f"wrote {report.out}: {report.episodes} episodes, {report.frames} frames")
    for store_key, spec in sorted(report.keys.items()):
        print(f"  {store_key:<28} <- {spec}")
    if report.ignored:
        print("not imported " + ", ".join(report.ignored))
    return 0
