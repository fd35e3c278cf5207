"""`gelfusion record --rig RIG --out STORE`: teleoperated demonstrations into an episode store."""

from __future__ import annotations

import argparse

from gelfusion.commands._args import output_path, positive_float, positive_int

EPILOG = """\
examples:
  gelfusion record --rig fr5_gelsight --out data/wipe_real.zarr --task wipe
  gelfusion record --rig my_rig.yaml --out demos.zarr --input gamepad --gamepad /dev/input/js0
  gelfusion record --rig my_rig.yaml --out demos.zarr --input script --script "1:start,11:stop,12:quit"

Keyboard: s start, e end and save, d discard, q quit. Gamepad (Linux joystick API): A start,
B end and save, X discard, Y quit. The operator moves the robot (its own teleoperation or hand
guiding); this command only reads it. Each dataset step is the synchronised observation at a
main-camera frame, rate_hz apart (rig file); action = end-effector pose + gripper width at the
step (UMI). Episodes are appended atomically: a crash or Ctrl-C loses only the open episode.
An existing store is appended to (same keys and image sizes required).
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("--rig", required=True, help="rig YAML, or a built-in rig name (sim)")
    parser.add_argument(
        "--out", required=True, type=output_path, help="episode store to create or append to"
    )
    parser.add_argument("--task", default="", help="task name stored with each episode")
    parser.add_argument(
        "--input",
        default="keyboard",
        choices=("keyboard", "gamepad", "script"),
        help="command source",
    )
    parser.add_argument(
        "--gamepad", default="/dev/input/js0", help="joystick device for --input gamepad"
    )
    parser.add_argument(
        "--script",
        default="",
        help='for --input script: "SECONDS:COMMAND,..." (start, stop, discard, quit)',
    )
    parser.add_argument(
        "--max-episodes", type=positive_int, default=None, help="stop after this many saved"
    )
    parser.add_argument("--seconds", type=positive_float, default=None, help="stop after this long")


def parse_script(text: str):
    from gelfusion.errors import ConfigError
    from gelfusion.hardware.recorder import Command

    events = []
    for item in filter(None, (x.strip() for x in text.split(","))):
        t, _, name = item.partition(":")
        try:
            events.append((float(t), Command(name.strip().lower())))
        except ValueError:
            raise ConfigError(
                f"--script item {item!r}: expected SECONDS:COMMAND with COMMAND in "
                f"{[c.value for c in Command]}"
            ) from None
    if not events:
        raise ConfigError('--input script needs --script, e.g. "1:start,5:stop,6:quit"')
    return events


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from gelfusion.data.episodes import EpisodeStore
    from gelfusion.hardware.recorder import GamepadInput, KeyboardInput, Recorder, ScriptedInput
    from gelfusion.hardware.rig import Rig, load_rig
    from gelfusion.hardware.sync import PoseBuffer, Synchronizer

    config = load_rig(args.rig)
    if args.input == "script":
        device = ScriptedInput(parse_script(args.script))
    elif args.input == "gamepad":
        device = GamepadInput(args.gamepad)
    else:
        device = KeyboardInput()
    out = Path(args.out)
    store = EpisodeStore(out, mode="a") if out.exists() else EpisodeStore.create(out)
    try:
        with Rig(config).open() as rig:
            sync = Synchronizer(rig.buffers, PoseBuffer(), config.sync_config())
            recorder = Recorder(sync, store, rig.robot, device, config.rate_hz, {"task": args.task})
            if args.input == "keyboard":
                print("keys: s start, e end+save, d discard, q quit")
            report = recorder.run(max_episodes=args.max_episodes, timeout_s=args.seconds)
    finally:
        device.close()
    print(
        f"{len(report.saved)} episode(s) saved ({sum(report.saved)} steps), "
        f"{len(report.discarded)} discarded, {report.invalid_steps} unsynchronised steps; "
        f"{out} now has {store.n_episodes} episodes"
    )
    return 0
