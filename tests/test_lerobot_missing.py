"""Without LeRobot (Python 3.11, or the extra not installed) the core works and the two LeRobot
commands fail in one line naming the extra and the Python it needs."""

from __future__ import annotations

import sys

import gelfusion.data
from gelfusion.cli import main


def test_export_without_lerobot_names_the_extra_and_python(monkeypatch, tmp_path, capsys):
    for name in [m for m in sys.modules if m == "lerobot" or m.startswith("lerobot.")]:
        monkeypatch.setitem(sys.modules, name, None)  # import lerobot(.x) -> ImportError
    monkeypatch.setitem(sys.modules, "lerobot", None)
    monkeypatch.delitem(sys.modules, "gelfusion.data.lerobot", raising=False)
    monkeypatch.delattr(gelfusion.data, "lerobot", raising=False)
    for argv in (
        ["export", str(tmp_path / "s.zarr"), "--to", "lerobot", "--out", str(tmp_path / "o")],
        ["import", str(tmp_path / "d"), "--from", "lerobot", "--out", str(tmp_path / "s.zarr")],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert err.startswith("LeRobotMissingError:")
        assert "'lerobot' extra" in err and "Python >= 3.12" in err


def test_help_does_not_import_lerobot(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "lerobot", None)
    try:
        main(["export", "--help"])
    except SystemExit as e:
        assert e.code == 0
    assert "--to" in capsys.readouterr().out
