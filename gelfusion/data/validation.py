"""Validation and description of an EpisodeStore: one line per problem, naming store, key, numbers."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gelfusion.schema import SCHEMA

if TYPE_CHECKING:
    from gelfusion.data.episodes import EpisodeStore

NAN_SCAN_CHUNK = 65536  # frames read at a time when scanning low-dim arrays for NaN


def _dtype_ok(key: str, shape: tuple[int, ...], dtype: np.dtype) -> bool:
    """Schema check; low-dim float streams may be float32 or float64 (the authors' data mixes them)."""
    spec = SCHEMA[key]
    if spec.dtype.kind == "f":
        return np.dtype(dtype).kind == "f" and spec.matches(shape, spec.dtype)
    return spec.matches(shape, dtype)


def _expected(key: str) -> str:
    spec = SCHEMA[key]
    if spec.dtype.kind == "f":
        return spec.describe().replace(spec.dtype.name, "float32 or float64")
    return spec.describe()


def check_store(
    store: EpisodeStore, required: tuple[str, ...] = (), decode: bool = False
) -> list[str]:
    """All problems of a store: lengths vs episode_ends, schema dtypes/shapes, NaN, missing keys;
    with `decode`, also every chunk of the other (image) arrays, episode by episode."""
    name, frames, problems = store.name, store.n_frames, []
    if store.n_episodes and not required and not store.keys:
        problems.append(f"{name}: data/ is empty but meta/episode_ends says {frames} frames")
    for key in required:
        if key not in store:
            have = ", ".join(store.keys) or "none"
            problems.append(f"{name}: data/{key} is missing (store has: {have})")
    for key in store.keys:
        a = store.array(key)
        if a.ndim == 0:
            problems.append(f"{name}: data/{key} is a scalar, expected a frame axis")
            continue
        if a.shape[0] < frames:
            problems.append(
                f"{name}: data/{key} has {a.shape[0]} frames, meta/episode_ends says {frames}"
            )
        if key in SCHEMA and not _dtype_ok(key, a.shape[1:], a.dtype):
            problems.append(
                f"{name}: data/{key} is {tuple(a.shape)} {a.dtype}, expected {_expected(key)}"
            )
            continue
        if np.dtype(a.dtype).kind == "f" and a.ndim <= 2 and a.shape[0] >= frames:
            for s in range(0, frames, NAN_SCAN_CHUNK):
                bad = ~np.isfinite(a[s : min(s + NAN_SCAN_CHUNK, frames)])
                if bad.any():
                    f = s + int(np.argwhere(bad)[0][0])
                    ep = int(np.searchsorted(store.episode_ends, f, side="right"))
                    problems.append(f"{name}: data/{key} has NaN/inf at frame {f} (episode {ep})")
                    break
    if decode:
        problems += _decode_errors(store)
    for key in store.meta_keys:
        n = store.root["meta"][key].shape[0]
        if n < store.n_episodes:
            problems.append(
                f"{name}: meta/{key} has {n} entries, meta/episode_ends has {store.n_episodes} episodes"
            )
    return problems


def _torn_blosc_chunks(store: EpisodeStore, key: str) -> str | None:
    """A Blosc chunk shorter than its header's compressed size (numcodecs decodes such a torn
    file into garbage without an error): checked on v2 directory stores from the chunk files."""
    folder = store.path / "data" / key
    cfg = store.array(key).metadata.to_dict().get("compressor") or {}
    if store.zarr_format != 2 or not folder.is_dir() or cfg.get("id") != "blosc":
        return None
    for f in sorted(folder.iterdir()):
        if f.name.startswith("."):
            continue
        with f.open("rb") as fh:
            header = fh.read(16)
        cbytes = struct.unpack("<I", header[12:16])[0] if len(header) == 16 else -1
        if cbytes != f.stat().st_size:
            return (
                f"{store.name}: data/{key} chunk {f.name} is torn ({f.stat().st_size} bytes, "
                f"its header says {cbytes})"
            )
    return None


def _decode_errors(store: EpisodeStore) -> list[str]:
    """Decode every committed frame of the arrays the NaN scan did not read (images, >2-D)."""
    problems = []
    for key in store.keys:
        torn = _torn_blosc_chunks(store, key)
        if torn:
            problems.append(torn)
            continue
        a = store.array(key)
        if a.ndim <= 2 or a.shape[0] < store.n_frames:
            continue
        for e in range(store.n_episodes):
            start, stop = store.episode_bounds(e)
            try:
                a[start:stop]
            except Exception as err:  # any codec/IO failure is a corrupt chunk
                problems.append(
                    f"{store.name}: data/{key} episode {e} (frames {start}-{stop - 1}) cannot be "
                    f"decoded ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})"
                )
                break
    return problems


def _codec_name(a) -> str:
    codecs = list(getattr(a, "filters", ()) or ()) + list(getattr(a, "compressors", ()) or ())
    names = []
    for c in codecs:
        cfg = c.get_config() if hasattr(c, "get_config") else {}
        cid = cfg.get("id") or type(c).__name__
        if cid == "blosc":
            cid = f"blosc-{cfg.get('cname')}"
        names.append(str(cid))
    return "+".join(names) or "none"


def _size_on_disk(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def describe_store(store: EpisodeStore) -> dict:
    """Summary for `gelfusion inspect`: episodes, frames, keys (shape/dtype/codec), timing, size."""
    keys = {}
    for key in store.keys:
        a = store.array(key)
        keys[key] = {
            "shape": [store.n_frames, *a.shape[1:]],
            "stored_frames": int(a.shape[0]),
            "dtype": str(a.dtype),
            "chunks": list(a.chunks),
            "codec": _codec_name(a),
        }
    lengths = store.episode_lengths()
    info = {
        "store": str(store.path),
        "zarr_format": store.zarr_format,
        "episodes": store.n_episodes,
        "frames": store.n_frames,
        "episode_length": {
            "min": int(lengths.min()) if len(lengths) else 0,
            "mean": float(lengths.mean()) if len(lengths) else 0.0,
            "max": int(lengths.max()) if len(lengths) else 0,
        },
        "keys": keys,
        "meta": store.meta_keys,
        "size_bytes": _size_on_disk(store.path),
        "duration_s": None,
        "frame_rate_hz": None,
        "uncommitted_frames": max(
            [v["stored_frames"] - store.n_frames for v in keys.values()] + [0]
        ),
    }
    if "timestamp" in store and store.n_frames > 1:
        ts = store.read("timestamp").astype(np.float64)
        inner = np.ones(len(ts) - 1, dtype=bool)
        inner[store.episode_ends[:-1] - 1] = False  # no steps across episode boundaries
        dts = np.diff(ts)[inner]
        if len(dts) and np.median(dts) > 0:
            dt = float(np.median(dts))
            info["frame_rate_hz"] = 1.0 / dt
            info["duration_s"] = float(store.n_frames * dt)
    if "task" in store.meta_keys:
        tasks, counts = np.unique(
            store.root["meta"]["task"][: store.n_episodes], return_counts=True
        )
        info["tasks"] = {str(t): int(c) for t, c in zip(tasks, counts)}
    if "success" in store.meta_keys and store.n_episodes:
        info["success_rate"] = float(np.mean(store.root["meta"]["success"][: store.n_episodes]))
    return info
