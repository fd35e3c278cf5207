"""`gelfusion sensors`, `record` and `deploy` end to end (video-file rig, scripted input, sim rig)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from gelfusion import cli, schema
from gelfusion.data.episodes import EpisodeStore
from gelfusion.hardware.robot import RobotState, register_robot

sys.path.insert(0, str(Path(__file__).parent))
from test_hardware_gelsight import make_gel_video  # noqa: E402


def video_rig(tmp_path, robot_type="sim-less-test", **extra) -> Path:
    """A rig whose cameras are looping video files: wrist camera + one GelSight."""
    writer = cv2.VideoWriter(
        str(tmp_path / "wrist.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48)
    )
    for i in range(30):
        writer.write(np.full((48, 64, 3), 5 * i, np.uint8))
    writer.release()
    make_gel_video(tmp_path / "gel.avi", fps=30.0)
    rig = {
        "name": "video_rig",
        "rate_hz": 10,
        "cameras": {
            schema.CAMERA: {"device": str(tmp_path / "wrist.avi"), "fps": 30},
            schema.GEL_LEFT: {
                "device": str(tmp_path / "gel.avi"),
                "fps": 30,
                "latency_s": 0.0,
                "gelsight": {
                    "crop": [10, 10, 10, 10],
                    "size": [32, 32],
                    "background": "calib/left.png",
                    "background_frames": 5,
                },
            },
        },
        "robot": {"type": robot_type},
        "sync": {"tolerance_s": 0.05},
        **extra,
    }
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    return path


def test_sensors_reports_every_stream_saves_frames_and_calibrates_the_gelsight(tmp_path, capsys):
    rig = video_rig(tmp_path)
    rc = cli.main(
        [
            "sensors",
            "--config",
            str(rig),
            "--seconds",
            "0.6",
            "--out",
            str(tmp_path / "check"),
            "--capture-background",
            "--json",
        ]
    )
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {schema.CAMERA, schema.GEL_LEFT}
    assert 20 < report[schema.CAMERA]["rate_hz"] < 36
    assert report[schema.GEL_LEFT]["shape"] == [32, 32, 3]  # cropped + resized
    assert (tmp_path / "check" / "camera0_rgb.png").is_file()
    assert Path(report[schema.GEL_LEFT]["background_saved"]) == tmp_path / "calib" / "left.png"
    assert (tmp_path / "calib" / "left.png").is_file()


class Slider:
    def __init__(self, speed=0.1):
        self.t0, self.speed = time.monotonic(), speed

    def get_state(self):
        t = time.monotonic()
        return RobotState(t, np.array([self.speed * (t - self.t0), 0, 0.2]), np.zeros(3), 0.04)

    def command(self, cmd):
        raise AssertionError("record must not command the robot")

    def stop(self):
        pass


def test_record_writes_scripted_episodes_from_a_rig_file(tmp_path, capsys):
    register_robot("test-slider", Slider)
    rig = video_rig(tmp_path, robot_type="test-slider")
    store = tmp_path / "demos.zarr"
    args = ["record", "--rig", str(rig), "--out", str(store), "--input", "script", "--task", "wipe"]
    assert cli.main([*args, "--script", "0.2:start,1.0:stop,1.1:quit"]) == 0
    assert "1 episode(s) saved" in capsys.readouterr().out
    s = EpisodeStore(store)
    assert s.n_episodes == 1 and s.episode_meta(0)["task"] == "wipe"
    assert s.get_episode(0)[schema.GEL_LEFT].shape[1:] == (32, 32, 3)


def test_a_bad_rig_file_is_one_line_error(tmp_path, capsys):
    rig = video_rig(tmp_path, safety={"max_linear_sped": 0.1})
    assert cli.main(["sensors", "--config", str(rig), "--out", str(tmp_path / "check")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ConfigError:") and "max_linear_sped" in err and "\n" not in err


def test_unknown_robot_type_names_how_to_add_an_adapter(tmp_path, capsys):
    rig = video_rig(tmp_path, robot_type="fr5")
    assert (
        cli.main(
            [
                "record",
                "--rig",
                str(rig),
                "--out",
                str(tmp_path / "x.zarr"),
                "--input",
                "script",
                "--script",
                "1:quit",
            ]
        )
        == 2
    )
    assert "robot.type 'fr5' is not registered" in capsys.readouterr().err


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_deploy_runs_a_saved_policy_on_the_sim_rig_and_reports_timing(
    tmp_path, tiny_policy, capsys
):
    tiny_policy.save_pretrained(tmp_path / "policy")
    out = tmp_path / "deploy.json"
    rc = cli.main(
        [
            "deploy",
            "--policy",
            str(tmp_path / "policy"),
            "--rig",
            "sim",
            "--seconds",
            "1.5",
            "--inference-steps",
            "4",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    report = json.loads(out.read_text())
    assert report["stop_reason"] == "", report
    assert report["chunks"] >= 2 and report["commands_sent"] > 25
    assert report["loop_rate_hz_median"] > 25  # 50 Hz target
    assert report["inference_latency_ms_median"] > 0 and "missed_deadlines" in report
    assert "loop_rate_hz_median" in capsys.readouterr().out


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_deploy_temporal_ensemble_takes_eval_s_decay_and_reports_it(tmp_path, tiny_policy, capsys):
    """`--temporal-ensemble DECAY` as in `gelfusion eval`; `--ensemble` keeps the rig's decay;
    the two together are refused."""
    tiny_policy.save_pretrained(tmp_path / "policy")
    base = ["deploy", "--policy", str(tmp_path / "policy"), "--rig", "sim", "--seconds", "1"]
    base += ["--inference-steps", "2"]
    reports = {}
    for name, flags in (
        ("off", []),
        ("decay", ["--temporal-ensemble", "0.5"]),
        ("rig", ["--ensemble"]),
    ):
        out = tmp_path / f"{name}.json"
        assert cli.main([*base, *flags, "--json", str(out)]) == 0
        reports[name] = json.loads(out.read_text())
    assert reports["off"]["temporal_ensemble"] is None
    assert reports["decay"]["temporal_ensemble"] == 0.5 and reports["decay"]["stop_reason"] == ""
    assert reports["rig"]["temporal_ensemble"] == 0.1  # the sim rig's runner default
    capsys.readouterr()
    assert cli.main([*base, "--ensemble", "--temporal-ensemble", "0.2"]) == 2
    assert "not allowed with" in capsys.readouterr().err
