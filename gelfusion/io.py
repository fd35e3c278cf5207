"""Atomic writes, the one place for them: a reader (or a resumed run) never sees a half-written file.
Also the one directory lock (a run directory, an episode store: one writer each).

Every helper writes into a hidden temporary sibling of the target (same directory, so the final
`os.replace` is a rename on one file system), flushes it to disk and renames it over the target.
A failure at any point removes the temporary and leaves the previous target untouched.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _temp_sibling(path: Path, suffix: str = "") -> Path:
    # Unique per writer, so two processes writing the same target never share a temporary.
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp{suffix}")


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, keep_suffix: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on a clean exit rename it over `path`.

    For writers that need a file name (matplotlib's `savefig`, PyAV, `torch.save` to a path).
    `keep_suffix` keeps the target's extension last, since some writers pick the format from it.
    The temporary may be a file or a directory; it is removed if the block raises.
    """
    path = Path(path)
    tmp = _temp_sibling(path, path.suffix if keep_suffix else "")
    try:
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any, *, indent: int | None = 2) -> None:
    """Write `obj` as JSON to `path` atomically."""
    write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


def lock_directory(path: str | os.PathLike) -> int | None:
    """An exclusive flock on a directory itself (no lock file for a reader to trip over), held
    while the returned descriptor stays open and dropped by the kernel when the process dies, so a
    killed writer never blocks the next one. None when another process holds it."""
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd
