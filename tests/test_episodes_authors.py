"""The authors' released layout (UMI's ReplayBuffer: zarr v2, replay_buffer.zip, JPEG-XL images
through imagecodecs' numcodecs codecs, no action/timestamp keys) opens and loads for training."""

from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from gelfusion.data.dataset import SequenceDataset
from gelfusion.data.episodes import EpisodeStore
from gelfusion.schema import (
    CAMERA,
    DEMO_END_POSE,
    DEMO_START_POSE,
    DIFF_INTENSITY,
    EEF_POS,
    EEF_ROT,
    GEL_LEFT,
    GEL_RIGHT,
    GRIPPER,
)

# The config UMI's own `JpegXl(level=99, numthreads=1)` codec writes into .zarray (its
# __init__ arguments, with the numcodecs id that imagecodecs' Jpegxl shares).
UMI_JPEGXL = {
    "id": "imagecodecs_jpegxl",
    "level": 99,
    "effort": None,
    "distance": None,
    "lossless": None,
    "decodingspeed": None,
    "photometric": None,
    "planar": None,
    "usecontainer": None,
    "index": None,
    "keeporientation": None,
    "numthreads": 1,
}
LENGTHS = (6, 5)
IMAGE_PX = 48  # the release is 224 px; small here to keep the test fast (the code path is the same)


def build_authors_zip(tmp: Path) -> tuple[Path, dict[str, np.ndarray]]:
    """Write a v2 directory store as UMI does, patch the codec config to theirs, zip it (stored)."""
    from imagecodecs.numcodecs import Jpegxl, register_codecs

    register_codecs()
    n = sum(LENGTHS)
    rng = np.random.default_rng(0)
    t = np.arange(n)[:, None]
    arrays = {
        EEF_POS: 0.01 * t * np.ones(3),  # float64, as in parts of the release
        EEF_ROT: (0.02 * t * np.array([0.0, 0.0, 1.0])).astype(np.float32),
        GRIPPER: np.full((n, 1), 0.05, dtype=np.float32),
        DEMO_START_POSE: np.zeros((n, 6)),
        DEMO_END_POSE: np.ones((n, 6)),
        DIFF_INTENSITY: rng.random((n, 2)).astype(np.float32),
    }
    y, x = np.mgrid[0:IMAGE_PX, 0:IMAGE_PX]
    smooth = np.stack([x * 4, y * 4, (x + y) * 2], -1).astype(np.uint8)  # JPEG-XL friendly
    for key in (CAMERA, GEL_LEFT, GEL_RIGHT):
        arrays[key] = np.stack([np.roll(smooth, i, axis=1) for i in range(n)])

    src = tmp / "replay_buffer.zarr"
    root = zarr.open_group(src, mode="w", zarr_format=2)
    data, meta = root.require_group("data"), root.require_group("meta")
    for key, v in arrays.items():
        image = v.ndim == 4
        data.create_array(
            key,
            data=v,
            chunks=(1, *v.shape[1:]) if image else v.shape,
            compressors=Jpegxl(level=99, numthreads=1) if image else None,
        )
    meta.create_array("episode_ends", data=np.cumsum(LENGTHS).astype(np.int64))
    for key in (CAMERA, GEL_LEFT, GEL_RIGHT):
        zarray = src / "data" / key / ".zarray"
        cfg = json.loads(zarray.read_text())
        cfg["compressor"] = UMI_JPEGXL
        zarray.write_text(json.dumps(cfg))
    dst = tmp / "replay_buffer.zip"
    with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_STORED) as zf:
        for f in sorted(src.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(src).as_posix())
    return dst, arrays


@pytest.fixture(scope="module")
def authors_zip(tmp_path_factory):
    return build_authors_zip(tmp_path_factory.mktemp("authors"))


def test_authors_zip_opens_validates_and_decodes_jpegxl(authors_zip):
    path, arrays = authors_zip
    with EpisodeStore(path) as store:
        assert store.zarr_format == 2
        assert store.episode_ends.tolist() == list(np.cumsum(LENGTHS))
        assert store.array(CAMERA).compressors[0].get_config()["id"] == "imagecodecs_jpegxl"
        assert store.array(EEF_POS).dtype == np.float64
        assert store.problems() == []
        decoded = store.read(GEL_RIGHT)
        # level 99 is near-lossless: mean error well below one grey level
        assert np.abs(decoded.astype(int) - arrays[GEL_RIGHT]).mean() < 1.0
        np.testing.assert_array_equal(store.read(DIFF_INTENSITY), arrays[DIFF_INTENSITY])


def test_authors_zip_loads_for_training_resized_with_derived_actions(authors_zip, caplog):
    path, arrays = authors_zip
    sizes = {CAMERA: (32, 32), GEL_LEFT: (24, 24), GEL_RIGHT: (24, 24)}
    with caplog.at_level(logging.INFO, logger="gelfusion.data.dataset"):
        ds = SequenceDataset(path, sizes, val_ratio=0.0)
    assert "gel_left_rgb stored at 48x48, resized once on load to 24x24" in caplog.text
    assert "derived" in caplog.text
    sample = ds[3]
    assert sample["obs"][CAMERA].shape == (2, 3, 32, 32)
    assert sample["obs"][GEL_LEFT].shape == (2, 3, 24, 24)
    assert sample["obs"][EEF_POS].dtype == torch.float32  # float64 in the store
    assert sample["action"].shape == (16, 10)
    # action[0] of the window at frame 3 is the pose of frame 4 (the next pose)
    np.testing.assert_allclose(sample["action"][0, :3].numpy(), arrays[EEF_POS][4], atol=1e-6)
    np.testing.assert_allclose(sample["action"][0, 9].item(), 0.05, atol=1e-6)


def test_authors_zip_imports_into_an_appendable_store(authors_zip, tmp_path):
    from gelfusion.data.convert import import_store
    from gelfusion.data.synthetic import synthetic_episode

    path, arrays = authors_zip
    with EpisodeStore(path) as src:
        decoded = src.read(CAMERA)
    store = import_store(path, tmp_path / "mine.zarr", task="wipe")
    assert store.episode_ends.tolist() == list(np.cumsum(LENGTHS))
    assert store.array(EEF_POS).dtype == np.float32 and store.array(DIFF_INTENSITY).shape[1:] == (
        2,
    )
    np.testing.assert_array_equal(store.read(CAMERA), decoded)  # no second lossy pass
    assert store.episode_meta(1) == {
        "task": "wipe",
        "seed": -1,
        "success": True,
        "source": "import:replay_buffer.zip",
    }
    ep = synthetic_episode(4, np.random.default_rng(0), (IMAGE_PX, IMAGE_PX), (IMAGE_PX, IMAGE_PX))
    ep.pop("timestamp")
    for key in (DEMO_START_POSE, DEMO_END_POSE):
        ep[key] = np.zeros((4, 6), np.float32)
    ep[DIFF_INTENSITY] = np.zeros((4, 2), np.float32)
    store.append_episode(ep, {"task": "wipe", "source": "sim-expert"})
    assert store.n_episodes == 3
