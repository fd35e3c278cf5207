"""The `gelfusion` command. Each sub-command lives in `gelfusion/commands/<name>.py` and exposes
`add_arguments(parser)` and `run(args) -> int`; they are imported lazily so `--help` stays fast.

User mistakes (`GelfusionError`) and environment failures (a path that cannot be written, a full
disk, a store another process is creating, an unreadable YAML file) are printed as one line on
stderr with exit code 2, never as a traceback. Anything else is a bug in gelfusion: its traceback
is shown, with a line saying so, and the exit code is 1.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
import traceback

from gelfusion.errors import GelfusionError
from gelfusion.threads import configure_cpu

# name -> (module under gelfusion.commands, one-line help). Keep sorted by pipeline stage.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo", "collect, train and evaluate a small wiping policy end to end (minutes, CPU)"),
    "model-summary": ("model_summary", "parameter counts per module, condition dim, shapes"),
    "inspect": ("inspect", "describe and validate an episode store"),
    "export": ("export", "write an episode store as a LeRobot dataset (lerobot extra)"),
    "import": ("import_", "read a LeRobot dataset into an episode store (lerobot extra)"),
    "sim-sensor": ("sim_sensor", "press an object into the simulated GelSight and plot Fig. 2"),
    "collect": ("collect", "record scripted-expert demonstrations of a simulated task"),
    "pretrain": (
        "pretrain",
        "pretrain a task's wrist and GelSight encoders on privileged simulation labels",
    ),
    "render": ("render", "render an expert episode of a simulated task to mp4"),
    "train": ("train", "train a policy preset on an episode store"),
    "eval": ("eval", "roll a trained policy out on a task's test scenarios"),
    "dagger": (
        "dagger",
        "a policy's rollouts taken over by the expert where it goes wrong, stored",
    ),
    "ablate": ("ablate", "the paper's ablation study on a simulated task"),
    "bench": ("bench", "inference latency: reference vs optimised predict_action"),
    "sensors": ("sensors", "open every sensor of a rig and report rate, latency, drops"),
    "record": ("record", "teleoperated recording into an episode store"),
    "deploy": ("deploy", "run a policy in the real-time loop against a robot rig"),
}


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line (exit 2) instead of the usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gelfusion", description="Visuotactile diffusion policies (GelFusion, CoRL 2025)."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        mod = importlib.import_module(f"gelfusion.commands.{module}")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


# errno -> what it means for the user, appended to the operating system's message.
_OS_HINTS = {
    errno.ENOSPC: "the disk is full; free space or write elsewhere",
    errno.EDQUOT: "the disk quota is exceeded; free space or write elsewhere",
    errno.EACCES: "no permission; choose a path you can write or fix its permissions",
    errno.EPERM: "not permitted; choose a path you can write or fix its permissions",
    errno.EROFS: "the file system is read-only; write elsewhere",
}
# zarr errors raised when a store (or one of its arrays) appears while we create it.
_ZARR_CONCURRENT = ("ContainsArrayError", "ContainsGroupError", "ContainsArrayAndGroupError")


def _one_line(message: str) -> str:
    """A message on one line; an error re-raised from a DataLoader worker keeps its own last line
    (torch prefixes it with the worker's traceback)."""
    lines = [line.strip() for line in str(message).strip().splitlines() if line.strip()]
    if not lines:
        return ""
    if any(line.startswith("Original Traceback") for line in lines):
        last = lines[-1]
        return last.split(": ", 1)[1] if ": " in last else last
    return "; ".join(lines)


def environment_error(e: BaseException) -> str | None:
    """The one-line report of a failure that comes from the machine or the files, not from a bug
    in gelfusion (None when `e` is not one)."""
    if isinstance(e, OSError):
        paths = " -> ".join(str(p) for p in (e.filename, e.filename2) if p is not None)
        what = e.strerror or _one_line(str(e)) or type(e).__name__
        hint = _OS_HINTS.get(e.errno)
        return f"{type(e).__name__}: {paths + ': ' if paths else ''}{what}" + (
            f" ({hint})" if hint else ""
        )
    if type(e).__module__.startswith("zarr") and type(e).__name__ in _ZARR_CONCURRENT:
        return (
            f"StoreError: {_one_line(str(e))}: another process created it at the same time; "
            "write one store from one process"
        )
    if isinstance(e, UnicodeDecodeError):  # a config, rig or JSON file full of binary
        return (
            f"ConfigError: a file that should be text (YAML, JSON) is not UTF-8 ({e.reason} at "
            f"byte {e.start})"
        )
    yaml = sys.modules.get("yaml")
    if yaml is not None and isinstance(e, yaml.YAMLError):
        return f"ConfigError: not valid YAML ({_one_line(str(e))})"
    return None


def main(argv: list[str] | None = None) -> int:
    configure_cpu()  # before any command imports torch: OpenMP reads its environment once
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a bad argument (already reported in one line)
        return int(e.code or 0)
    try:
        return int(args._run(args) or 0)
    except GelfusionError as e:
        print(f"{type(e).__name__}: {_one_line(str(e))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the boundary: every failure ends in one report
        line = environment_error(e)
        if line is not None:
            print(line, file=sys.stderr)
            return 2
        traceback.print_exc()
        print(
            f"gelfusion: internal error ({type(e).__name__}); this is a bug in gelfusion, please "
            "report it with the traceback above",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
