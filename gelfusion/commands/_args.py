"""argparse `type=` validators shared by the commands: a bad number is refused while the command
line is parsed (one usage line, exit 2), before anything is collected, trained or moved. Also the
policy arguments `eval` and `dagger` share (`add_sim_size`, `policy_and_size`).

Kept free of heavy imports: `gelfusion --help` builds every parser.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

# Actions executed per predicted chunk in simulated evaluations (UMI's receding horizon): the
# default of `gelfusion eval` and `gelfusion ablate`, equal to `AgentSpec.n_action_steps` (which
# imports torch, so the parsers cannot read it).
EVAL_ACTION_STEPS = 6


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: episodes, trials, seeds, steps, workers)."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (random seeds, indices, counts where 0 means none or the default)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be >= 0")
    return value


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def positive_float(text: str) -> float:
    """A finite number > 0 (durations in seconds)."""
    value = _float(text)
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be a finite number > 0")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (decay rates, where 0 means none)."""
    value = _float(text)
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be a finite number >= 0")
    return value


def torch_device(text: str) -> str:
    """A torch device this machine has: 'cpu', 'cuda', 'cuda:N' with N below the GPU count."""
    if text == "cpu":
        return text
    import torch  # only for devices other than the default

    try:
        device = torch.device(text)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a torch device (cpu, cuda, cuda:N)"
        ) from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise argparse.ArgumentTypeError(f"{text!r}: this machine has no CUDA GPU")
        if device.index is not None and device.index >= count:
            raise argparse.ArgumentTypeError(
                f"{text!r}: this machine has {count} GPU(s), cuda:0..cuda:{count - 1}"
            )
    elif device.type != "cpu":
        raise argparse.ArgumentTypeError(f"{text!r}: only cpu and cuda devices are supported")
    return text


def output_path(text: str) -> Path:
    """A file or directory this command will write: refused now, before any work (a robot run, a
    collection), when a file stands where a directory must be or the place is not writable."""
    path = Path(text)
    if path.exists():
        place = path if path.is_dir() else path.parent
    else:
        place = path.parent
        while not place.exists() and place != place.parent:
            place = place.parent
        if not place.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: {place} is a file, not a directory")
    if not os.access(place, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text}: {place} is not writable")
    return path


def add_sim_size(p: argparse.ArgumentParser) -> None:
    """`--size` of a command that rolls an exported policy out in simulation."""
    p.add_argument(
        "--size",
        default=None,
        choices=["small", "paper"],
        help="simulation image size (default: the size the policy was trained at)",
    )


def policy_and_size(args) -> tuple[str | None, str]:
    """(the exported policy's absolute path, or None for another `--agent`; the simulation size:
    `--size`, else the size the policy was trained at, else the default). A missing `--policy`
    or a broken export fails here, in one line."""
    from gelfusion.config import DEFAULT_SIZE
    from gelfusion.errors import ConfigError
    from gelfusion.eval import exported_config
    from gelfusion.models.policy import GelFusionPolicy

    if args.agent != "policy":
        return None, args.size or DEFAULT_SIZE
    if not args.policy:
        raise ConfigError("--policy is required with --agent policy")
    policy = str(Path(args.policy).resolve())
    GelFusionPolicy.from_pretrained(policy)
    return policy, args.size or exported_config(policy).size


def add_demonstration_options(p: argparse.ArgumentParser) -> None:
    """How the scripted expert's demonstrations are collected (`collect`, `ablate`): DART noise
    and insertion's scenario mix, rim dwell, grasp miss and grasp offset;
    `gelfusion.collect.collect` checks the values."""
    from gelfusion.sim.perturbation import BURST_RATE

    p.add_argument(
        "--dart-noise",
        type=float,
        default=0.0,
        metavar="M",
        help="std (m) of DART noise bursts on the executed TCP position in the expert's free-space"
        " phases; the store keeps the expert's clean actions (default 0: none)",
    )
    p.add_argument(
        "--dart-rate",
        type=float,
        default=BURST_RATE,
        help="chance per clean free-space step that a 2-6 step noise burst starts"
        f" (default {BURST_RATE})",
    )
    p.add_argument(
        "--dart-over-hole",
        action="store_true",
        help="insertion: the bursts also act, sideways only, while the expert brings the carried"
        " peg's tip down over the hole (default: free space only)",
    )
    p.add_argument(
        "--contact-fraction",
        type=float,
        default=None,
        metavar="F",
        help="insertion: share of contact-corrected scenarios, where the expert's coarse alignment"
        " lands the peg on the rim and touch corrects it (default: the paper's 1/3)",
    )
    p.add_argument(
        "--rim-dwell",
        type=non_negative_int,
        default=0,
        metavar="STEPS",
        help="insertion: control steps the expert holds the peg pressed on the rim before it backs"
        " off and shifts onto the hole (default 0: at once, on the simulator's contact force)",
    )
    add_grasp_options(p)


def add_grasp_options(p: argparse.ArgumentParser) -> None:
    """Insertion's off-centre grasps and carries (`collect`, `ablate`, `pretrain`)."""
    p.add_argument(
        "--grasp-miss",
        type=float,
        default=0.0,
        metavar="M",
        help="insertion: the expert's descent lands up to M (m, uniform over the disc) beside the"
        " peg and slides onto it at the grasp height before it closes (default 0: on the peg)",
    )
    p.add_argument(
        "--grasp-offset",
        type=float,
        default=0.0,
        metavar="M",
        help="insertion: the expert closes up to M (m, uniform over the disc) beside the peg's"
        " centre, so the carried peg sits off-centre along the pads (default 0: centred)",
    )
    p.add_argument(
        "--hole-miss",
        type=float,
        default=0.0,
        metavar="M",
        help="insertion: the expert's carry ends up to M (m, uniform over the disc) beside the"
        " hole; lowered there, it slides the peg's tip over the hole (default 0: over the hole)",
    )


def demonstration_options(args) -> dict:
    """The keyword arguments of `gelfusion.collect.collect` that `add_demonstration_options` read."""
    return {
        "dart_noise": args.dart_noise,
        "dart_rate": args.dart_rate,
        "contact_fraction": args.contact_fraction,
        "rim_dwell": args.rim_dwell,
        "grasp_miss": args.grasp_miss,
        "grasp_offset": args.grasp_offset,
        "dart_over_hole": args.dart_over_hole,
        "hole_miss": args.hole_miss,
    }
