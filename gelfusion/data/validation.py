"""Validation and description of an EpisodeStore: one line per problem, naming store, key, numbers."""

from __future__ import annotations

import contextlib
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
        if a.ndim <= 2 and a.shape[0] >= frames:
            for s in range(0, frames, NAN_SCAN_CHUNK):
                stop = min(s + NAN_SCAN_CHUNK, frames)
                try:
                    values = a[s:stop]
                except Exception as err:  # noqa: BLE001 - any codec/IO failure is a bad chunk
                    problems.append(
                        f"{name}: data/{key} frames {s}-{stop - 1} cannot be decoded "
                        f"({type(err).__name__}: {_first_line(err)})"
                    )
                    break
                if np.dtype(a.dtype).kind != "f":
                    continue
                bad = ~np.isfinite(values)
                if bad.any():
                    f = s + int(np.argwhere(bad)[0][0])
                    ep = int(np.searchsorted(store.episode_ends, f, side="right"))
                    problems.append(f"{name}: data/{key} has NaN/inf at frame {f} (episode {ep})")
                    break
    if decode:
        problems += _decode_errors(store)
    for key in store.meta_keys:
        m = store.root["meta"][key]
        if m.shape[0] < store.n_episodes:
            problems.append(
                f"{name}: meta/{key} has {m.shape[0]} entries, meta/episode_ends has "
                f"{store.n_episodes} episodes"
            )
        elif decode:
            try:
                m[: store.n_episodes]
            except Exception as err:  # noqa: BLE001 - any codec/IO failure is a bad chunk
                problems.append(
                    f"{name}: meta/{key} cannot be decoded ({type(err).__name__}: "
                    f"{_first_line(err)})"
                )
    return problems


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def chunk_file_problems(store: EpisodeStore, keys: tuple[str, ...] | None = None) -> list[str]:
    """File-level damage of the chunks holding committed frames, found without decoding: a
    missing chunk file (zarr would silently read zeros) in a store that writes every chunk, and a
    torn Blosc chunk (numcodecs decodes it into garbage). Directory stores only; fast enough to
    run before every training run (a stat and 16 bytes per chunk)."""
    problems = []
    if store.path.suffix == ".zip" or not store.path.is_dir():
        return problems
    complete = bool((store.root.attrs.get("gelfusion") or {}).get("complete_chunks"))
    for key in store.keys if keys is None else keys:
        if key not in store:
            continue
        a = store.array(key)
        if a.ndim == 0 or a.shape[0] < store.n_frames:
            continue  # reported by check_store
        if complete:
            missing = _missing_chunk(store, key, a)
            if missing:
                problems.append(missing)
                continue
        torn = _torn_blosc_chunks(store, key)
        if torn:
            problems.append(torn)
    return problems


def _missing_chunk(store: EpisodeStore, key: str, a) -> str | None:
    """The first chunk file absent among those that hold committed frames, as one line."""
    import itertools

    if store.n_frames == 0:
        return None
    rows = -(-store.n_frames // a.chunks[0])  # chunks along the frame axis with committed frames
    grid = [range(rows), *(range(n) for n in a.cdata_shape[1:])]
    folder = store.path / a.path
    for coords in itertools.product(*grid):
        chunk = a.metadata.encode_chunk_key(coords)
        if not (folder / chunk).is_file():
            first = coords[0] * a.chunks[0]
            last = min(first + a.chunks[0], store.n_frames) - 1
            frames = f"frame {first}" if first == last else f"frames {first}-{last}"
            return f"{store.name}: data/{key} chunk {chunk} ({frames}) is missing"
    return None


def _torn_blosc_chunks(store: EpisodeStore, key: str) -> str | None:
    """A Blosc chunk shorter than its header's compressed size (numcodecs decodes such a torn
    file into garbage without an error): checked on v2 directory stores from the chunk files."""
    folder = store.path / "data" / key
    cfg = store.array(key).metadata.to_dict().get("compressor") or {}
    if store.zarr_format != 2 or not folder.is_dir() or cfg.get("id") != "blosc":
        return None
    for f in sorted(folder.iterdir()):
        if f.name.startswith(".") or f.name.endswith(".partial") or not f.is_file():
            continue  # metadata, and the temporaries of an interrupted chunk write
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
    damaged = chunk_file_problems(store)
    problems += damaged
    for key in store.keys:
        if any(f"data/{key} " in p for p in damaged):
            continue
        a = store.array(key)
        if a.ndim <= 2 or a.shape[0] < store.n_frames:
            continue
        for e in range(store.n_episodes):
            start, stop = store.episode_bounds(e)
            try:
                a[start:stop]
            except Exception:  # noqa: BLE001 - any codec/IO failure is a corrupt chunk
                problems.append(frame_error(store, key, a, start, stop))
                break
    return problems


def frame_error(store: EpisodeStore, key: str, a, start: int, stop: int) -> str:
    """One line naming the first frame in [start, stop) of data/key that cannot be decoded."""
    for f in range(start, stop):
        try:
            a[f]
        except Exception as err:  # noqa: BLE001 - any codec/IO failure is a corrupt chunk
            e = int(np.searchsorted(store.episode_ends, f, side="right"))
            return (
                f"{store.name}: data/{key} frame {f} (episode {e}) cannot be decoded "
                f"({type(err).__name__}: {_first_line(err)})"
            )
    return f"{store.name}: data/{key} frames {start}-{stop - 1} cannot be decoded"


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
    with contextlib.suppress(Exception):  # a damaged timestamp chunk: `--check` names it
        _timing(store, info)
    with contextlib.suppress(Exception):  # a damaged meta chunk: `--check` names it
        if "task" in store.meta_keys:
            tasks, counts = np.unique(
                store.root["meta"]["task"][: store.n_episodes], return_counts=True
            )
            info["tasks"] = {str(t): int(c) for t, c in zip(tasks, counts)}
        if "success" in store.meta_keys and store.n_episodes:
            info["success_rate"] = float(np.mean(store.root["meta"]["success"][: store.n_episodes]))
    return info


def _timing(store: EpisodeStore, info: dict) -> None:
    """Frame rate and duration from the timestamps (median step within episodes)."""
    if "timestamp" in store and store.n_frames > 1:
        ts = store.read("timestamp").astype(np.float64)
        inner = np.ones(len(ts) - 1, dtype=bool)
        inner[store.episode_ends[:-1] - 1] = False  # no steps across episode boundaries
        dts = np.diff(ts)[inner]
        if len(dts) and np.median(dts) > 0:
            dt = float(np.median(dts))
            info["frame_rate_hz"] = 1.0 / dt
            info["duration_s"] = float(store.n_frames * dt)
