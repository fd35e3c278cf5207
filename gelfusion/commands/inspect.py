"""`gelfusion inspect STORE`: describe an episode store and, with --check, validate all of it."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "store", help="episode store: a zarr directory or a .zip (replay_buffer.zip)"
    )
    parser.add_argument("--json", action="store_true", help="print the description as JSON")
    parser.add_argument(
        "--check",
        action="store_true",
        help="full validation: lengths vs meta/episode_ends, dtypes, shapes, NaN, and decoding every "
        "image frame; exit 2 on the first problem",
    )
    parser.epilog = (
        "Shows episodes, frames, keys with shapes/dtypes/codecs, duration, frame rate and size. "
        "Example: gelfusion inspect data/wipe.zarr --check"
    )


def _human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GB"


def _print_table(info: dict) -> None:
    lengths = info["episode_length"]
    print(
        f"store        {info['store']}  (zarr v{info['zarr_format']}, {_human_bytes(info['size_bytes'])})"
    )
    print(
        f"episodes     {info['episodes']}  (length min {lengths['min']}, mean {lengths['mean']:.1f}, max {lengths['max']})"
    )
    print(f"frames       {info['frames']}")
    if info["frame_rate_hz"]:
        print(f"frame rate   {info['frame_rate_hz']:.2f} Hz, duration {info['duration_s']:.1f} s")
    else:
        print("frame rate   unknown (no timestamp key)")
    if info.get("tasks"):
        print("tasks        " + ", ".join(f"{t or '?'} x{c}" for t, c in info["tasks"].items()))
    if "success_rate" in info:
        print(f"success      {100 * info['success_rate']:.0f}%")
    if info["uncommitted_frames"]:
        print(
            f"note         {info['uncommitted_frames']} uncommitted frames of an interrupted append"
            " (ignored; removed when the store is next opened for appending)"
        )
    width = max([len(k) for k in info["keys"]] + [3])
    print(f"\n{'key':<{width}}  {'shape':<22} {'dtype':<8} {'chunks':<18} codec")
    for key, k in info["keys"].items():
        shape = "(" + ", ".join(map(str, k["shape"])) + ")"
        chunks = "(" + ", ".join(map(str, k["chunks"])) + ")"
        print(f"{key:<{width}}  {shape:<22} {k['dtype']:<8} {chunks:<18} {k['codec']}")
    if info["meta"]:
        print(f"\nper-episode meta: {', '.join(info['meta'])}")


def run(args: argparse.Namespace) -> int:
    from gelfusion.data.episodes import EpisodeStore
    from gelfusion.errors import DatasetError

    with EpisodeStore(args.store, validate=False) as store:
        info = store.info()
        problems = store.problems(decode=True) if args.check else []
    if args.check:
        info["problems"] = problems
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        _print_table(info)
        if args.check and not problems:
            print("\ncheck        ok")
    if problems:
        extra = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise DatasetError(problems[0] + extra)
    return 0
