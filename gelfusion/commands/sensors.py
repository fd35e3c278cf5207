"""`gelfusion sensors --config RIG`: open every camera of a rig, report rate/latency/drops, save frames."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from gelfusion.commands._args import output_path, positive_float

EPILOG = """\
examples:
  gelfusion sensors --config fr5_gelsight --seconds 5 --out sensor_check
  gelfusion sensors --config my_rig.yaml --capture-background     # GelSights must not touch anything
  gelfusion sensors --config sim

Per stream: frames received, measured rate, interval jitter, frames dropped (timestamp gaps at
the nominal fps), stale reads, age of the newest frame when sampled, and the rig file's latency.
The robot is not opened. With --capture-background each GelSight averages its
`background_frames` no-contact frames and writes them to its `background` path (relative to the
rig file), or to OUT/<key>_background.png if none is set.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument(
        "--config",
        "--rig",
        dest="config",
        required=True,
        help="rig YAML, or a built-in rig name (sim)",
    )
    parser.add_argument(
        "--seconds", type=positive_float, default=3.0, help="measurement time (default 3)"
    )
    parser.add_argument(
        "--out",
        default="sensor_check",
        type=output_path,
        help="folder for one PNG per stream (default sensor_check)",
    )
    parser.add_argument(
        "--capture-background", action="store_true", help="calibrate and save GelSight backgrounds"
    )
    parser.add_argument("--json", action="store_true", help="print the measurements as JSON")


def measure(rig, seconds: float) -> dict[str, dict]:
    """Sample every stream for `seconds`: counters and frame ages, per key."""
    import numpy as np

    ages = {k: [] for k in rig.buffers}
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        now = time.monotonic()
        for k, buf in rig.buffers.items():
            t = buf.newest_time()
            if t is not None:
                ages[k].append(now - t)
        time.sleep(0.01)
    out = {}
    for k, buf in rig.buffers.items():
        st = buf.stats()
        ts = np.array([f.timestamp for f in buf.frames()])
        jitter = float(np.std(np.diff(ts))) if len(ts) > 2 else float("nan")
        cam = rig.config.cameras.get(k)
        out[k] = {
            "frames": st.frames,
            "rate_hz": round(st.rate_hz, 1),
            "jitter_ms": round(jitter * 1e3, 1),
            "dropped": st.dropped,
            "stale_reads": st.stale_reads,
            "age_ms_median": round(float(np.median(ages[k])) * 1e3, 1) if ages[k] else None,
            "latency_s_configured": cam.latency_s if cam else 0.0,
        }
    return out


def run(args: argparse.Namespace) -> int:
    import cv2

    from gelfusion.errors import HardwareError
    from gelfusion.hardware.gelsight import GelSight
    from gelfusion.hardware.rig import Rig, load_rig

    config = load_rig(args.config)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with Rig(config).open(robot=False) as rig:
        results = measure(rig, args.seconds)
        for key, buf in rig.buffers.items():
            frame = buf.latest()
            if frame is None:
                raise HardwareError(f"{key}: no frame received in {args.seconds} s")
            path = out_dir / f"{key}.png"
            cv2.imwrite(str(path), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
            results[key]["frame"] = str(path)
            results[key]["shape"] = list(frame.image.shape)
            source = rig.sources.get(key)
            if isinstance(source, GelSight):
                if args.capture_background:
                    source.capture_background()
                    bg = source.config.background or str(out_dir / f"{key}_background.png")
                    results[key]["background_saved"] = str(source.save_background(bg))
                if source.background is not None:
                    results[key]["force_proxy"] = round(
                        source.features(frame.image)["force_proxy"], 4
                    )
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"rig {config.name} ({config.path}), {args.seconds:.1f} s")
    cols = (
        "frames",
        "rate_hz",
        "jitter_ms",
        "dropped",
        "stale_reads",
        "age_ms_median",
        "latency_s_configured",
    )
    print(f"{'stream':<15}" + "".join(f"{c:>{len(c) + 2}}" for c in cols))
    for key, r in results.items():
        print(f"{key:<15}" + "".join(f"{str(r[c]):>{len(c) + 2}}" for c in cols))
    for key, r in results.items():
        extra = "".join(f", {k} {r[k]}" for k in ("force_proxy", "background_saved") if k in r)
        print(f"{key}: frame {r['shape']} saved to {r['frame']}{extra}")
    return 0
