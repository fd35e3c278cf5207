"""The `gelfusion` command. Each sub-command lives in `gelfusion/commands/<name>.py` and exposes
`add_arguments(parser)` and `run(args) -> int`; they are imported lazily so `--help` stays fast.

User mistakes (`GelfusionError`) are printed as one line on stderr with exit code 2, never as a
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from gelfusion.errors import GelfusionError
from gelfusion.threads import configure_cpu

# name -> (module under gelfusion.commands, one-line help). Keep sorted by pipeline stage.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "collect, train and evaluate a small wiping policy end to end (minutes, CPU)"),
    "model-summary": ("model_summary", "parameter counts per module, condition dim, shapes"),
    "inspect": ("inspect", "describe and validate an episode store"),
    "sim-sensor": ("sim_sensor", "press an object into the simulated GelSight and plot Fig. 2"),
    "collect": ("collect", "record scripted-expert demonstrations of a simulated task"),
    "render": ("render", "render an expert episode of a simulated task to mp4"),
    "train": ("train", "train a policy preset on an episode store"),
    "eval": ("eval", "roll a trained policy out on a task's test scenarios"),
    "ablate": ("ablate", "the paper's ablation study on a simulated task"),
    "bench": ("bench", "inference latency: reference vs optimised predict_action"),
    "sensors": ("sensors", "open every sensor of a rig and report rate, latency, drops"),
    "record": ("record", "teleoperated recording into an episode store"),
    "deploy": ("deploy", "run a policy in the real-time loop against a robot rig"),
}


def _available() -> dict[str, tuple[str, str]]:
    """Commands whose module exists (later issues add the rest)."""
    found = {}
    for name, (module, help_) in COMMANDS.items():
        if importlib.util.find_spec(f"gelfusion.commands.{module}") is not None:
            found[name] = (module, help_)
    return found


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gelfusion", description="Visuotactile diffusion policies (GelFusion, CoRL 2025)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_)
        mod = importlib.import_module(f"gelfusion.commands.{module}")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    configure_cpu()  # before any command imports torch: OpenMP reads its environment once
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except GelfusionError as e:
        print(f"{type(e).__name__}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
