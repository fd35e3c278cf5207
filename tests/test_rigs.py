"""Rig files: shipped in the package by name, typed sections, one-line errors for bad files."""

from __future__ import annotations

from pathlib import Path

import pytest

import gelfusion
from gelfusion.errors import ConfigError
from gelfusion.hardware.rig import RIGS_DIR, available_rigs, load_rig
from gelfusion.hardware.runner import RunnerConfig
from gelfusion.hardware.safety import SafetyLimits
from gelfusion.hardware.sync import SyncConfig


def test_rigs_load_by_name_from_the_installed_package():
    assert RIGS_DIR.parent == Path(gelfusion.__file__).parent
    assert {"sim", "fr5_gelsight"} <= set(available_rigs())
    assert load_rig("sim").path == str(RIGS_DIR / "sim.yaml")


def test_rig_sections_are_typed_and_timing_follows_the_devices():
    rig = load_rig("fr5_gelsight")
    assert isinstance(rig.runner, RunnerConfig) and isinstance(rig.sync, SyncConfig)
    assert isinstance(rig.safety, SafetyLimits)
    assert rig.runner.control_hz == 100.0 and rig.runner.action_dt == pytest.approx(0.1)
    assert rig.sync.camera_latency_s == {
        "camera0_rgb": 0.1,
        "gel_left_rgb": 0.08,
        "gel_right_rgb": 0.08,
    }
    assert (rig.sync.robot_latency_s, rig.sync.gripper_latency_s) == (0.02, 0.05)
    assert rig.safety.max_linear_speed == 0.15
    assert rig.runner_config() is not rig.runner  # callers may set the policy's format on a copy


def test_a_rig_path_still_works_and_a_set_field_beats_the_derived_one(tmp_path):
    path = tmp_path / "rig.yaml"
    path.write_text("robot: {type: sim, latency_s: 0.03}\nrate_hz: 5\nrunner: {obs_dt: 0.4}\n")
    rig = load_rig(str(path))
    assert rig.name == "rig" and rig.runner.action_dt == pytest.approx(0.2)
    assert rig.runner.obs_dt == 0.4 and rig.sync.robot_latency_s == 0.03


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the rig file is empty"),
        ("- a\n- b\n", "must be a mapping of fields"),
        (
            "robot: {type: sim}\nsafety: {max_linear_speed: fast}\n",
            "safety.max_linear_speed='fast' must be a number",
        ),
        (
            "robot: {type: sim}\nrunner: {control_hz: -1}\n",
            "runner: control_hz=-1.0 must be a finite number > 0",
        ),
        (
            "robot: {type: sim}\nsync: {tolerence_s: 1}\n",
            "unknown field 'sync.tolerence_s'; valid fields: tolerance_s",
        ),
        (
            "robot: {type: sim}\ncameras: {camera0_rgb: {fps: 30}}\n",
            "cameras.camera0_rgb.device is required",
        ),
        (
            "robot: {type: sim}\nsafety: {workspace_min: [a, 0, 0]}\n",
            "safety.workspace_min=['a', 0, 0] must be a list of 3 numbers",
        ),
        (
            "robot: {type: sim}\ncameras: {camera0_rgb: {device: [1]}}\n",
            "cameras.camera0_rgb.device=[1] must be an integer or a string",
        ),
        ("robot: 3\n", "robot=3 must be a mapping of fields"),
        ("robot: {type: sim}\nrate_hz: 0\n", "rate_hz=0.0 must be > 0"),
    ],
)
def test_a_bad_rig_file_is_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_rig(str(path))
    assert str(e.value).startswith(str(path)) and message in str(e.value)
    assert "\n" not in str(e.value)


def test_an_unknown_rig_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="not a built-in rig.*fr5_gelsight, sim"):
        load_rig("simm")
