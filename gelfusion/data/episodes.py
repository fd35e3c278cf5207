"""EpisodeStore: the replay buffer of Diffusion Policy / UMI (flat `data/<key>` arrays whose first
axis is the frame index over all episodes, plus cumulative `meta/episode_ends`), with atomic appends.

Format. Our stores are zarr **v2-format** directory stores, the format of the authors' release and
of DP/UMI's zarr-2 `ReplayBuffer`, so their tools open our stores and ours open theirs. Images are
chunked one frame per chunk and compressed losslessly with Blosc-zstd (bit-shuffle): lossless
because the tactile dynamic feature thresholds |I_t - I_{t-1}| at 15/255 and lossy artefacts move
pixels across that threshold; Blosc because it ships with numcodecs (no imagecodecs needed to
read) and decodes a 96 px frame ~3x faster than PNG and ~30x faster than lossless JPEG-XL, for
files ~1.3-1.6x larger (measured on a noisy render). Any numcodecs codec can be chosen at
`create` instead (e.g. `imagecodecs.numcodecs.Jpegxl`, the authors' choice). Reading accepts v2
and v3 stores, directories and `.zip` files (the authors ship `replay_buffer.zip`; zip stores are
read-only, make one with `export_zip`).

Atomic append. One writer at a time (an flock on the store directory). Readers trust only
`meta/episode_ends`. An append first writes the episode's frames beyond the committed length of
every array, then the per-episode meta, and commits last by appending to `meta/episode_ends`
(zarr's LocalStore replaces files atomically). A writer killed before the commit leaves arrays
longer than `episode_ends` (or a trailing `episode_ends` entry still at its fill value 0);
opening the store for writing cuts those tails, and an interrupted append in this process
(Ctrl-C, exception) rolls back at once. An array *shorter* than `episode_ends` cannot come from
an interrupted append: it is corruption.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gelfusion.data.validation import check_store, describe_store
from gelfusion.errors import DatasetError
from gelfusion.io import atomic_path, lock_directory
from gelfusion.schema import IMAGE_KEYS, SCHEMA

log = logging.getLogger(__name__)

LOWDIM_CHUNK = 1024  # frames per chunk of a low-dim array
META_CHUNK = 1024  # episodes per chunk of a meta array


@dataclass
class EpisodeMeta:
    """Per-episode metadata stored under `meta/` (one entry per episode)."""

    task: str = ""  # task name, e.g. "wipe"
    seed: int = -1  # scenario seed (-1: unknown)
    success: bool = True  # demonstrations are successful unless marked otherwise
    source: str = "unknown"  # "sim-expert", "teleop", "import:<name>", ...


META_DTYPES = {"task": str, "seed": np.int64, "success": bool, "source": str}


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def default_compressor(image: bool):
    from numcodecs import Blosc

    # Bit-shuffle helps uint8 images (~0.7x on noisy renders) and float streams alike.
    return Blosc(cname="zstd", clevel=5 if image else 3, shuffle=Blosc.BITSHUFFLE)


def _open_zarr_store(path: Path, mode: str):
    from zarr.storage import LocalStore, ZipStore

    if path.suffix == ".zip":
        if mode != "r":
            raise DatasetError(
                f"{path.name}: zip stores are read-only; append to a directory store"
            )
        return ZipStore(path, mode="r")
    return LocalStore(path, read_only=(mode == "r"))


class EpisodeStore:
    """A zarr episode store: `data/<key>` (frames of all episodes) and `meta/episode_ends`."""

    def __init__(self, path: str | os.PathLike, mode: str = "r", validate: bool = True):
        """Open an existing store; `mode` "r" (read) or "a" (append; repairs an interrupted append)."""
        import zarr

        from gelfusion.data.codecs import register_codecs

        register_codecs()
        self.path = Path(path)
        self.name = self.path.name
        self.mode = mode
        if mode not in ("r", "a"):
            raise DatasetError(f"{self.name}: mode must be 'r' or 'a', got {mode!r}")
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such episode store")
        self._lock_fd: int | None = None
        if mode == "a":
            self._lock_writer()
        self._store = _open_zarr_store(self.path, mode)
        try:
            self.root = zarr.open_group(self._store, mode="r" if mode == "r" else "r+")
        except (FileNotFoundError, zarr.errors.GroupNotFoundError):
            raise DatasetError(f"{self.name}: not a zarr episode store (no zarr group)") from None
        except (zipfile.BadZipFile, ValueError, OSError) as e:  # broken zip or metadata
            raise DatasetError(
                f"{self.name}: cannot open as zarr ({type(e).__name__}: {e})"
            ) from None
        self._check_metadata()
        if "meta" not in self.root or "episode_ends" not in self.root["meta"]:
            raise DatasetError(f"{self.name}: meta/episode_ends is missing (not an episode store)")
        self.zarr_format = self.root.metadata.zarr_format
        self._load_ends()
        if mode == "a":
            self.recover()
        if validate:
            self.validate()

    def _member_names(self, group: str) -> list[str]:
        """Names of the folders under `group/` (arrays, in a healthy store), from the files."""
        if self.path.suffix == ".zip":
            with zipfile.ZipFile(self.path) as zf:
                parts = (n.split("/") for n in zf.namelist() if n.startswith(f"{group}/"))
                return sorted({p[1] for p in parts if len(p) > 2})
        folder = self.path / group
        return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []

    def _check_metadata(self) -> None:
        """Every array under data/ and meta/ opens: a damaged `.zarray`/`zarr.json` is a one-line
        error naming the array (zarr itself fails on listing the group, naming nothing)."""
        import zarr

        for group in ("data", "meta"):
            try:
                if group not in self.root:
                    continue
                list(self.root[group].array_keys())
                continue
            except Exception:  # noqa: BLE001 - find which member is damaged
                pass
            for name in self._member_names(group):
                try:
                    zarr.open_array(self._store, path=f"{group}/{name}", mode="r")
                except Exception as e:  # noqa: BLE001 - any parse failure is damaged metadata
                    raise DatasetError(
                        f"{self.name}: {group}/{name} has damaged metadata "
                        f"({type(e).__name__}: {_first_line(e)})"
                    ) from None
            raise DatasetError(f"{self.name}: {group}/ has damaged metadata")

    def _lock_writer(self) -> None:
        """One writer at a time: a second one's recovery would cut the first one's open episode.
        An flock on the store directory itself (no extra file for zarr to trip over); the kernel
        drops it when the process dies, so a killed writer never blocks the next one."""
        if self.path.suffix == ".zip":
            return
        fd = lock_directory(self.path)
        if fd is None:
            raise DatasetError(
                f"{self.name}: another writer has this store open (append from one process, "
                "one EpisodeStore at a time; close() the other)"
            )
        self._lock_fd = fd

    # ---- creation -------------------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | os.PathLike,
        image_compressor=None,
        overwrite: bool = False,
        attrs: dict | None = None,
    ) -> EpisodeStore:
        """Create an empty v2-format directory store and open it for appending.

        Atomic: the store is built in a hidden sibling and renamed into place, so a kill during
        creation leaves no store (never one without `meta/episode_ends`). `attrs` are extra root
        attributes written in the same step.
        """
        path = Path(path)
        if path.suffix == ".zip":
            raise DatasetError(f"{path.name}: create a directory store, then export_zip()")
        if path.exists():
            if not overwrite:
                raise DatasetError(f"{path}: already exists (pass overwrite=True to replace it)")
            if not any((path / m).exists() for m in (".zgroup", "zarr.json")):
                raise DatasetError(f"{path}: exists and is not a zarr store; refusing to delete it")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            cls._build_empty(path, image_compressor, attrs, overwrite)
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            raise DatasetError(
                f"{path}: another process created this store at the same time; write one store "
                "from one process"
            ) from None
        try:
            return cls(path, mode="a")
        except DatasetError as e:
            if "another writer" in str(e):
                raise DatasetError(
                    f"{path}: another process created this store at the same time and is "
                    "writing it; write one store from one process"
                ) from None
            raise

    @staticmethod
    def _build_empty(path: Path, image_compressor, attrs: dict | None, overwrite: bool) -> None:
        """Build the empty store in a hidden sibling, then rename it to `path` (replacing one)."""
        import zarr

        with atomic_path(path, keep_suffix=False) as tmp:
            root = zarr.open_group(tmp, mode="w", zarr_format=2)
            root.attrs.update(
                {
                    **(attrs or {}),
                    "gelfusion": {
                        "format": "episode-store/1",
                        "image_compressor": (
                            image_compressor or default_compressor(True)
                        ).get_config(),
                        "complete_chunks": True,  # every chunk is written, even all-zero ones
                    },
                }
            )
            root.require_group("data")
            meta = root.require_group("meta")
            meta.create_array("episode_ends", shape=(0,), chunks=(META_CHUNK,), dtype=np.int64)
            if overwrite and path.exists():  # move the old store aside, rename the new one in
                old = path.with_name(f".{path.name}.{os.getpid()}.old")
                os.replace(path, old)
                shutil.rmtree(old, ignore_errors=True)

    # ---- reading --------------------------------------------------------------------------
    def _load_ends(self) -> None:
        raw = self.root["meta/episode_ends"]
        if raw.ndim != 1 or np.dtype(raw.dtype).kind not in "iu":
            raise DatasetError(
                f"{self.name}: meta/episode_ends has shape {raw.shape} dtype {raw.dtype}, "
                "expected (E,) int64"
            )
        try:
            ends = np.asarray(raw[:], dtype=np.int64)
        except Exception as e:  # noqa: BLE001 - any codec/IO failure is a damaged chunk
            raise DatasetError(
                f"{self.name}: meta/episode_ends cannot be decoded ({type(e).__name__}: "
                f"{_first_line(e)})"
            ) from None
        # Trailing zeros are a commit cut short after the resize (still at the fill value 0):
        # those episodes were never committed.
        n = len(ends)
        while n > 0 and ends[n - 1] == 0:
            n -= 1
        self._torn_ends = len(ends) - n
        self.episode_ends = ends[:n]
        if n and self.episode_ends[0] <= 0:
            raise DatasetError(
                f"{self.name}: meta/episode_ends[0]={self.episode_ends[0]} must be > 0 "
                "(cumulative frame counts)"
            )
        if n > 1 and np.any(np.diff(self.episode_ends) <= 0):
            i = int(np.argmax(np.diff(self.episode_ends) <= 0))
            raise DatasetError(
                f"{self.name}: meta/episode_ends is not strictly increasing (entry {i + 1}: "
                f"{self.episode_ends[i + 1]} after {self.episode_ends[i]})"
            )

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.n_episodes else 0

    @property
    def keys(self) -> list[str]:
        return sorted(self.root["data"].array_keys())

    @property
    def meta_keys(self) -> list[str]:
        return sorted(k for k in self.root["meta"].array_keys() if k != "episode_ends")

    def __contains__(self, key: str) -> bool:
        return key in self.root["data"]

    def array(self, key: str):
        """The raw zarr array `data/<key>` (may hold uncommitted frames past `n_frames`)."""
        if key not in self:
            raise DatasetError(
                f"{self.name}: data/{key} is missing (store has: {', '.join(self.keys) or 'none'})"
            )
        return self.root["data"][key]

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Committed frames [start, stop) of one key."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        return self.array(key)[start:stop]

    def episode_bounds(self, i: int) -> tuple[int, int]:
        start = int(self.episode_ends[i - 1]) if i > 0 else 0
        return start, int(self.episode_ends[i])

    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    def get_episode(self, i: int, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        start, stop = self.episode_bounds(i)
        return {k: self.array(k)[start:stop] for k in (keys or self.keys)}

    def read_meta(self, key: str) -> np.ndarray:
        """(n_episodes,) one meta entry of every committed episode."""
        if key not in self.meta_keys:
            raise DatasetError(
                f"{self.name}: meta/{key} is missing (store has: "
                f"{', '.join(self.meta_keys) or 'none'})"
            )
        return np.asarray(self.root["meta"][key][: self.n_episodes])

    def episode_meta(self, i: int) -> dict:
        """The meta entries of episode i that the store has (the authors' release has none)."""
        out = {}
        for k in self.meta_keys:
            v = self.root["meta"][k][i]
            out[k] = v.item() if hasattr(v, "item") else v
        return out

    # ---- writing --------------------------------------------------------------------------
    def _check_writable(self) -> None:
        if self.mode != "a":
            raise DatasetError(f"{self.name}: opened read-only; open with mode='a' to append")

    def recover(self) -> int:
        """Cut what an interrupted append left past the commit point; returns frames dropped."""
        self._check_writable()
        meta = self.root["meta"]
        if self._torn_ends:
            meta["episode_ends"].resize((self.n_episodes,))
        dropped = 0
        data = self.root["data"]
        if self.n_episodes == 0:  # nothing committed: the first episode defines the keys
            for k in list(data.array_keys()):
                dropped = max(dropped, data[k].shape[0])
                del data[k]
            for k in self.meta_keys:
                del meta[k]
        else:
            for k in data.array_keys():
                a = data[k]
                if a.shape[0] > self.n_frames:
                    dropped = max(dropped, a.shape[0] - self.n_frames)
                    a.resize((self.n_frames, *a.shape[1:]))
            for k in self.meta_keys:
                if meta[k].shape[0] > self.n_episodes:
                    meta[k].resize((self.n_episodes,))
        partial = self._remove_partial_files()
        if dropped or self._torn_ends or partial:
            log.warning(
                "%s: removed %d frames and %d partial chunk files of an interrupted append",
                self.name,
                dropped,
                partial,
            )
        self._torn_ends = 0
        return dropped

    def _remove_partial_files(self) -> int:
        """Delete the `<chunk>.<uuid>.partial` files a writer killed mid-chunk leaves (zarr writes
        a chunk there, then renames it): never part of the store, they only confuse checks."""
        if self.path.suffix == ".zip":
            return 0
        found = [f for f in self.path.rglob("*.partial") if f.is_file()]
        for f in found:
            f.unlink(missing_ok=True)
        return len(found)

    def _prepare(self, episode: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
        """Check an episode's keys, lengths, shapes and dtypes; cast floats to the stored dtype."""
        if not episode:
            raise DatasetError(f"{self.name}: empty episode (no keys)")
        lengths = {k: len(v) for k, v in episode.items()}
        n = next(iter(lengths.values()))
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"{self.name}: episode arrays differ in length: {lengths}")
        if n == 0:
            raise DatasetError(f"{self.name}: episode has 0 frames")
        if self.n_episodes and set(episode) != set(self.keys):
            raise DatasetError(
                f"{self.name}: episode keys {sorted(episode)} differ from the store's {self.keys}"
            )
        out = {}
        for k, v in episode.items():
            v = np.asarray(v)
            spec = SCHEMA.get(k)
            if spec is not None and spec.dtype.kind == "f" and v.dtype.kind == "f":
                v = v.astype(spec.dtype, copy=False)
            if spec is not None and not spec.matches(v.shape[1:], v.dtype):
                raise DatasetError(
                    f"{self.name}: episode {k} is {v.shape} {v.dtype}, expected {spec.describe()}"
                )
            if v.dtype.kind == "f" and not np.isfinite(v).all():
                raise DatasetError(f"{self.name}: episode {k} contains NaN or inf")
            if k in self:
                a = self.array(k)
                if a.shape[1:] != v.shape[1:]:
                    raise DatasetError(
                        f"{self.name}: episode {k} frames are {v.shape[1:]}, store has {a.shape[1:]}"
                    )
                v = v.astype(a.dtype, copy=False)
            out[k] = v
        return out, n

    def _create_array(self, key: str, v: np.ndarray):
        image = key in IMAGE_KEYS or (v.ndim == 4 and v.dtype == np.uint8)
        if image:
            from numcodecs import get_codec

            compressor = get_codec(self.root.attrs["gelfusion"]["image_compressor"])
            chunks = (1, *v.shape[1:])  # one frame per chunk
        else:
            compressor = default_compressor(False)
            chunks = (LOWDIM_CHUNK, *v.shape[1:])
        return self.root["data"].create_array(
            key, shape=(0, *v.shape[1:]), chunks=chunks, dtype=v.dtype, compressors=compressor
        )

    def _write_tail(self, arr, start: int, values) -> None:
        arr.resize((start + len(values), *arr.shape[1:]))
        arr[start:] = values

    def append_episode(
        self, episode: dict[str, np.ndarray], meta: EpisodeMeta | dict | None = None
    ):
        """Append one episode atomically: every array gains len(episode) frames, or none does."""
        self._check_writable()
        if "gelfusion" not in self.root.attrs:
            raise DatasetError(f"{self.name}: not created by gelfusion; import it into a new store")
        episode, n = self._prepare(episode)
        if not isinstance(meta, EpisodeMeta):
            unknown = sorted(set(meta or {}) - set(META_DTYPES))
            if unknown:
                raise DatasetError(
                    f"{self.name}: unknown episode meta {unknown} (fields: {', '.join(META_DTYPES)})"
                )
            meta = EpisodeMeta(**(meta or {}))
        meta = asdict(meta)
        start = self.n_frames
        import zarr

        # Every chunk is written, even an all-zero one, so a missing chunk file is damage.
        with zarr.config.set({"array.write_empty_chunks": True}):
            try:
                for k, v in episode.items():  # 1. frames beyond the committed length
                    arr = self.array(k) if k in self else self._create_array(k, v)
                    self._write_tail(arr, start, v)
                meta_group = self.root["meta"]
                for k, dtype in META_DTYPES.items():  # 2. per-episode meta
                    if k not in meta_group:
                        meta_group.create_array(k, shape=(0,), chunks=(META_CHUNK,), dtype=dtype)
                    self._write_tail(
                        meta_group[k], self.n_episodes, np.array([meta[k]], dtype=dtype)
                    )
                # 3. commit: episode_ends last (a cut between resize and write leaves fill value 0)
                self._write_tail(meta_group["episode_ends"], self.n_episodes, np.array([start + n]))
            except BaseException:
                self._load_ends()
                self.recover()
                raise
        self.episode_ends = np.append(self.episode_ends, start + n)

    # ---- checks, description, export --------------------------------------------------------
    def problems(self, required: tuple[str, ...] = (), decode: bool = False) -> list[str]:
        """Every validation failure, one line each, naming the store, the key and the numbers;
        `decode` also decodes every image frame (slow: what `gelfusion inspect --check` does)."""
        return check_store(self, required, decode)

    def validate(self, required: tuple[str, ...] = ()) -> None:
        """Raise DatasetError with the first problem (lengths, dtypes, shapes, NaN, missing keys)."""
        found = self.problems(required)
        if found:
            extra = f" (and {len(found) - 1} more problems)" if len(found) > 1 else ""
            raise DatasetError(found[0] + extra)

    def info(self) -> dict:
        return describe_store(self)

    def export_zip(self, dst: str | os.PathLike) -> Path:
        """Write this (directory) store as an uncompressed zip, the layout the authors ship."""
        dst = Path(dst)
        if self.path.suffix == ".zip":
            raise DatasetError(f"{self.name}: already a zip store")
        self.validate()
        uncommitted = [k for k in self.keys if self.array(k).shape[0] != self.n_frames]
        if uncommitted:
            raise DatasetError(
                f"{self.name}: {uncommitted[0]} has uncommitted frames; open with mode='a' first"
            )
        with zipfile.ZipFile(dst, "w", compression=zipfile.ZIP_STORED) as zf:
            for f in sorted(self.path.rglob("*")):
                if f.is_file() and not f.name.endswith(".partial"):
                    zf.write(f, f.relative_to(self.path).as_posix())
        return dst

    def close(self) -> None:
        self._store.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the writer lock
            self._lock_fd = None

    def __del__(self) -> None:
        if getattr(self, "_lock_fd", None) is not None:
            os.close(self._lock_fd)

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"EpisodeStore({str(self.path)!r}, episodes={self.n_episodes}, frames={self.n_frames})"
        )
