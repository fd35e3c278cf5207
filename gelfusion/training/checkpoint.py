"""Atomic training checkpoints: write a new step directory, then swap a symlink onto it.

Layout of RUN_DIR/checkpoints/:
    step_000120/state.pt    model, EMA, optimizer, scheduler, RNG states, data position, step
    step_000120/meta.json   format version, step, epoch, validation loss, config, sha256 of state.pt
    latest -> step_000120   symlinks, replaced with os.replace (atomic on POSIX)
    best   -> step_000100
A kill at any moment leaves `latest` pointing at a complete directory (or absent before the first
save); directories no link points to are removed after each save.

Why not `Accelerator.save_state`/`load_state`: it resumes bit-identically too (measured with
benchmarks/resume_accelerate.py: the same weight digests as an uninterrupted run), but the
scheduler, EMA and data position are not `prepare`d objects, so it would store them as custom
state that `load_state` unpickles with `weights_only=False` (a checkpoint could run code; ours
loads with `weights_only=True`); it skips RNG states it cannot load with an info-level log line
(a silently different resume; ours fails or warns); and it writes in place, with no checksum, so
the atomic swap and the sha256 below would still be needed around it.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch

from gelfusion.errors import CheckpointError

FORMAT_VERSION = 1
LINKS = ("latest", "best")


def rng_state() -> dict:
    """This process's python, numpy and torch (CPU + CUDA) generator states, as plain tensors."""
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {
            "name": name,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    random.setstate(_as_tuple(state["python"]))
    n = state["numpy"]
    np.random.set_state(
        (n["name"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _as_tuple(x):
    """python's random state is nested tuples; a round trip through torch.save may give lists."""
    return tuple(_as_tuple(v) for v in x) if isinstance(x, list | tuple) else x


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save_checkpoint(
    root: Path, state: dict, meta: dict, links: tuple[str, ...] = ("latest",)
) -> Path:
    """Write `state` (torch-serialisable) and `meta` (JSON) as root/step_XXXXXX, then point `links` at it."""
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{int(meta['step']):06d}"
    tmp = root / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:  # a failure (full disk, Ctrl-C) removes the partial directory; `latest` is untouched
        tmp.mkdir()
        with open(tmp / "state.pt", "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        meta = {**meta, "format_version": FORMAT_VERSION, "state_sha256": _sha256(tmp / "state.pt")}
        with open(tmp / "meta.json", "w") as f:
            json.dump(meta, f, indent=1, default=str)
            f.flush()
            os.fsync(f.fileno())
        final, n = root / name, 1
        while final.exists():  # the same step saved again (e.g. at an epoch end): never overwrite
            final, n = root / f"{name}.{n}", n + 1
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for link in links:
        _point(root, link, final.name)
    _fsync_dir(root)
    _prune(root)
    return final


def _point(root: Path, link: str, target: str) -> None:
    """Atomically make root/link a relative symlink to root/target."""
    tmp = root / f".{link}.tmp-{os.getpid()}"
    tmp.unlink(missing_ok=True)
    os.symlink(target, tmp)
    os.replace(tmp, root / link)


def _prune(root: Path) -> None:
    """Remove step directories and temporaries that neither `latest` nor `best` points to."""
    keep = {os.readlink(root / link) for link in LINKS if (root / link).is_symlink()}
    for child in root.iterdir():
        if child.name in LINKS or child.name in keep:
            continue
        if child.name.startswith(".") and not _left_by_dead_process(child.name):
            continue  # a live writer's temporary (the run lock makes that this process)
        if child.is_symlink():  # a link temporary left by a kill
            child.unlink()
        elif child.name.startswith(("step_", ".tmp-")):
            shutil.rmtree(child, ignore_errors=True)


def _left_by_dead_process(name: str) -> bool:
    """Whether a temporary named `...-<pid>` belongs to this process or to one no longer alive."""
    pid = name.rsplit("-", 1)[-1]
    if not pid.isdigit():
        return True
    if int(pid) == os.getpid():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


def find_checkpoint(root: Path, link: str = "latest") -> Path | None:
    """root/link resolved, or None when no checkpoint was ever saved; a dangling link is an error."""
    path = root / link
    if not path.is_symlink() and not path.exists():
        return None
    if not path.exists():
        raise CheckpointError(f"{path} points to {os.readlink(path)}, which does not exist")
    return path.resolve()


def load_checkpoint(path: Path) -> tuple[dict, dict]:
    """(state, meta) of a checkpoint directory; any damage is a one-line CheckpointError."""
    meta_file, state_file = path / "meta.json", path / "state.pt"
    if not meta_file.is_file() or not state_file.is_file():
        raise CheckpointError(
            f"{path}: expected meta.json and state.pt, found {sorted(p.name for p in path.iterdir())}"
        )
    try:
        meta = json.loads(meta_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{meta_file}: not valid JSON ({e})") from None
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{meta_file}: format_version {meta.get('format_version')!r}, this gelfusion reads {FORMAT_VERSION}"
        )
    if _sha256(state_file) != meta.get("state_sha256"):
        raise CheckpointError(
            f"{state_file}: contents do not match the sha256 in meta.json (truncated or corrupt)"
        )
    try:
        state = torch.load(state_file, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a bad file
        raise CheckpointError(
            f"{state_file}: cannot be read ({type(e).__name__}: {str(e).splitlines()[0]})"
        ) from None
    return state, meta


def state_digest(module: torch.nn.Module) -> str:
    """sha256 over every parameter and buffer, bit-exact: equal on all DDP replicas or a bug."""
    h = hashlib.sha256()
    for name, tensor in module.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
