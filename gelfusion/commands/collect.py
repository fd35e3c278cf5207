"""`gelfusion collect`: scripted-expert demonstrations of a simulated task into an EpisodeStore.

Only successful demonstrations are kept (failed ones are retried with a scenario of the same
kind) and a rerun appends only the missing episodes: see `gelfusion.collect`.
"""

from __future__ import annotations

import argparse

from gelfusion.commands._args import (
    add_demonstration_options,
    demonstration_options,
    non_negative_int,
    output_path,
    positive_int,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--task", required=True, choices=["wipe", "insertion", "chip_pick"], help="simulated task"
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=50,
        help="successful demonstrations wanted (default 50)",
    )
    p.add_argument(
        "--out",
        required=True,
        type=output_path,
        help="episode store directory (created or resumed)",
    )
    p.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        help="scenario seed (same seed -> same demonstrations)",
    )
    p.add_argument(
        "--size", choices=["small", "paper"], default="small", help="image sizes (small: 96/64 px)"
    )
    p.add_argument(
        "--camera-size",
        type=positive_int,
        nargs=2,
        metavar=("H", "W"),
        default=None,
        help="render the wrist camera at H x W px in place of the size's (a policy with a larger"
        " policy.camera_shape reads them; evaluation renders at that shape too)",
    )
    p.add_argument(
        "--workers", type=positive_int, default=1, help="parallel simulation processes (default 1)"
    )
    add_demonstration_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _fmt_key(key: tuple) -> str:
    return "/".join(str(k) for k in key if k is not None)


def run(args) -> int:
    from gelfusion.collect import collect

    summary = collect(
        args.task,
        args.out,
        args.episodes,
        args.seed,
        args.size,
        args.workers,
        progress=not args.no_progress,
        camera_size=args.camera_size,
        **demonstration_options(args),
    )
    kept, failed = summary["kept"], summary["failed"]
    attempts = summary["attempts"]
    print(
        f"{summary['store']}: {summary['episodes']} episodes ({summary['new']} slots this run, {summary['seconds']:.1f} s)"
    )
    if attempts:
        print(
            f"expert success: {kept.total()}/{attempts} = {kept.total() / attempts:.1%} (failed demonstrations discarded)"
        )
        if summary["modes"]:
            print(
                "discarded failures: "
                + ", ".join(f"{m}: {c}" for m, c in summary["modes"].most_common())
            )
    print(
        f"{'scenario kind':<16} {'stored':>7} {'failed (this run)':>18} {'plan (paper table)':>19}"
    )
    for key, want in sorted(summary["planned"].items(), key=lambda kv: str(kv[0])):
        print(f"{_fmt_key(key):<16} {summary['stored'][key]:>7} {failed[key]:>18} {want:>19}")
    return 0
