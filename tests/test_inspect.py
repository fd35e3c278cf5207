"""`gelfusion inspect`: description (table and JSON) and --check as the CLI's one-line error."""

from __future__ import annotations

import json

import pytest
import zarr

from gelfusion.cli import main
from gelfusion.data.synthetic import make_synthetic_store
from gelfusion.schema import CAMERA, GEL_LEFT


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("inspect") / "wipe.zarr"
    make_synthetic_store(path, 3, 8, camera_size=(16, 16), tactile_size=(12, 12)).close()
    return path


@pytest.fixture
def fresh_store(tmp_path):
    make_synthetic_store(tmp_path / "wipe.zarr", 3, 8, camera_size=(16, 16), tactile_size=(12, 12))
    return tmp_path / "wipe.zarr"


def test_json_lists_episodes_frames_and_keys_with_codecs(store, capsys):
    assert main(["inspect", str(store), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 3 and info["frames"] == 24
    assert info["keys"][CAMERA]["shape"] == [24, 16, 16, 3]
    assert info["keys"][CAMERA]["chunks"] == [1, 16, 16, 3]
    assert info["keys"][GEL_LEFT]["codec"] == "blosc-zstd"
    assert info["frame_rate_hz"] == pytest.approx(10.0)
    assert info["duration_s"] == pytest.approx(2.4)
    assert info["size_bytes"] > 0


def test_table_shows_keys_rate_and_check_ok(store, capsys):
    assert main(["inspect", str(store), "--check"]) == 0
    out = capsys.readouterr().out
    assert "episodes     3" in out and "10.00 Hz" in out
    assert "gel_right_rgb" in out and "check        ok" in out


def test_check_reports_corruption_as_one_line_and_exit_2(fresh_store, capsys):
    zarr.open_array(fresh_store / "data" / GEL_LEFT, mode="r+").resize((20, 12, 12, 3))
    assert main(["inspect", str(fresh_store), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == "DatasetError: wipe.zarr: data/gel_left_rgb has 20 frames, meta/episode_ends says 24"
    )


def test_missing_store_exits_2(tmp_path, capsys):
    assert main(["inspect", str(tmp_path / "none.zarr")]) == 2
    assert "none.zarr: no such episode store" in capsys.readouterr().err


def test_check_decodes_images_and_reports_a_corrupt_chunk(tmp_path, capsys):
    from imagecodecs.numcodecs import Jpegxl

    path = tmp_path / "wipe.zarr"
    make_synthetic_store(path, 3, 8, (16, 16), None, image_compressor=Jpegxl(lossless=True)).close()
    chunk = path / "data" / CAMERA / "10.0.0.0"  # frame 10: episode 1
    chunk.write_bytes(bytes(range(200)) * 3)  # garbage where a compressed frame was
    assert main(["inspect", str(path)]) == 0  # the description does not decode images
    capsys.readouterr()
    assert main(["inspect", str(path), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "DatasetError: wipe.zarr: data/camera0_rgb frame 10 (episode 1) cannot be decoded"
    )
    assert "\n" not in err


def test_check_finds_a_torn_chunk_file_that_blosc_would_decode_silently(fresh_store, capsys):
    chunk = fresh_store / "data" / GEL_LEFT / "3.0.0.0"
    size = chunk.stat().st_size
    chunk.write_bytes(chunk.read_bytes()[:40])  # e.g. an interrupted copy of the store
    assert main(["inspect", str(fresh_store), "--check"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"DatasetError: wipe.zarr: data/gel_left_rgb chunk 3.0.0.0 is torn (40 bytes, "
        f"its header says {size})"
    )
