"""LeRobot datasets (codebase v3.0) <-> EpisodeStore, through LeRobot's own writer and reader.

Export writes with `LeRobotDataset.create` / `add_frame` / `save_episode` / `finalize`; import
reads with `LeRobotDataset` on a local root (never the hub: the files are checked first, so a
missing one fails at once instead of starting a download). Key convention (LeRobot's names):

    camera0_rgb / gel_left_rgb / gel_right_rgb -> observation.images.{wrist, gel_left, gel_right}
    robot0_eef_pos + robot0_eef_rot_axis_angle + robot0_gripper_width -> observation.state (7)
    action (10: pos, rot6d, gripper width) -> action (derived from the poses when the store has none)
    any other stream, the store's own timestamps included -> gelfusion.<key>

Images are PNG inside the parquet files by default, which is lossless: the dynamic channel
thresholds frame differences at 15/255 and lossy video moves pixels across it. `video=True`
stores AV1 MP4 instead (smaller, lossy). Per-episode meta (task, seed, success, source) and the
key map go to `meta/gelfusion.json` beside LeRobot's metadata, so an import restores them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import datasets
import numpy as np
import pyarrow as pa
from huggingface_hub import constants as hub_constants
from lerobot.datasets import LeRobotDataset
from lerobot.datasets.video_utils import decode_video_frames
from lerobot.utils.import_utils import get_safe_default_video_backend

from gelfusion.data.dataset import derive_actions
from gelfusion.data.episodes import META_DTYPES, EpisodeMeta, EpisodeStore
from gelfusion.errors import ConfigError, DatasetError
from gelfusion.io import atomic_path, write_json_atomic
from gelfusion.schema import (
    ACTION,
    ACTION_DIM,
    CAMERA,
    DEMO_END_POSE,
    DEMO_START_POSE,
    DIFF_INTENSITY,
    EEF_POS,
    EEF_ROT,
    GEL_LEFT,
    GEL_RIGHT,
    GRIPPER,
    SCHEMA,
    TIMESTAMP,
)

log = logging.getLogger(__name__)

SIDECAR = "meta/gelfusion.json"  # per-episode meta and the key map, beside LeRobot's meta/
SIDECAR_FORMAT = "gelfusion-lerobot/1"
STATE = "observation.state"
EXTRA_PREFIX = "gelfusion."  # streams LeRobot policies should not read as observations
IMAGE_FEATURES = {
    CAMERA: "observation.images.wrist",
    GEL_LEFT: "observation.images.gel_left",
    GEL_RIGHT: "observation.images.gel_right",
}
# observation.state is the three pose streams side by side: (store key, names of its dims).
STATE_LAYOUT = (
    (EEF_POS, ("eef_pos_x", "eef_pos_y", "eef_pos_z")),
    (EEF_ROT, ("eef_rot_axis_angle_x", "eef_rot_axis_angle_y", "eef_rot_axis_angle_z")),
    (GRIPPER, ("gripper_width",)),
)
ACTION_NAMES = (
    "target_pos_x",
    "target_pos_y",
    "target_pos_z",
    *(f"target_rot6d_{i}" for i in range(6)),
    "target_gripper_width",
)
_POSE6 = ("pos_x", "pos_y", "pos_z", "rot_axis_angle_x", "rot_axis_angle_y", "rot_axis_angle_z")
EXTRA_NAMES = {
    DEMO_START_POSE: _POSE6,
    DEMO_END_POSE: _POSE6,
    DIFF_INTENSITY: ("left", "right"),
    TIMESTAMP: ("seconds",),
}
IMAGE_NAMES = ["height", "width", "channels"]
FPS_TOLERANCE = 1e-3  # relative: LeRobot's fps is an integer
_MAP_RE = re.compile(r"^(?P<key>[^\[\]=]+?)(\[(?P<start>\d*):(?P<stop>\d*)\])?$")


# ---------------------------------------------------------------------------------------- export


@dataclass
class ExportReport:
    """What `export_store` wrote."""

    out: Path
    episodes: int
    frames: int
    fps: int
    video: bool
    features: list[str]
    derived_action: bool


@contextlib.contextmanager
def offline():
    """No hub request while LeRobot opens a local dataset: where it finds files lacking and would
    download them, it raises at once instead (HF_HUB_OFFLINE for this block only)."""
    previous = hub_constants.HF_HUB_OFFLINE
    hub_constants.HF_HUB_OFFLINE = True
    try:
        yield
    finally:
        hub_constants.HF_HUB_OFFLINE = previous


def video_backend() -> str:
    """LeRobot's decoder choice (torchcodec where its FFmpeg loads, else PyAV), made quietly:
    LeRobot logs a multi-line warning when it falls back, which would break one-line errors."""
    datasets.disable_progress_bars()  # per-episode "Map" bars on stderr, for the same reason
    quiet = logging.getLogger("lerobot.utils.import_utils")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        return get_safe_default_video_backend()
    finally:
        quiet.setLevel(level)


def store_fps(store: EpisodeStore, fps: float | None = None) -> int:
    """The store's frame rate as LeRobot's integer fps (from its timestamps unless given)."""
    rate = fps if fps is not None else store.info()["frame_rate_hz"]
    if rate is None:
        raise DatasetError(
            f"{store.name}: no timestamp key to take the frame rate from; pass --fps"
        )
    if rate <= 0 or abs(rate - round(rate)) > FPS_TOLERANCE * rate:
        raise DatasetError(
            f"{store.name}: frame rate {rate:.4f} Hz is not a whole number of frames per second "
            "(LeRobot's fps is an integer)"
        )
    return int(round(rate))


def _extra_names(key: str, dims: int) -> list[str]:
    names = EXTRA_NAMES.get(key)
    return (
        list(names)
        if names is not None and len(names) == dims
        else [f"{key}_{i}" for i in range(dims)]
    )


def store_features(store: EpisodeStore, video: bool) -> tuple[dict, dict]:
    """(LeRobot features, key map: LeRobot key, or KEY[a:b] for a slice of a vector -> store key)."""
    missing = [k for k, _ in STATE_LAYOUT if k not in store]
    if missing:
        raise DatasetError(
            f"{store.name}: observation.state needs {', '.join(missing)} (store has: {', '.join(store.keys)})"
        )
    features, keymap = {}, {}
    for key in store.keys:
        a = store.array(key)
        if key in IMAGE_FEATURES or (a.ndim == 4 and a.dtype == np.uint8 and a.shape[-1] == 3):
            name = IMAGE_FEATURES.get(key, f"observation.images.{key}")
            features[name] = {
                "dtype": "video" if video else "image",
                "shape": tuple(int(s) for s in a.shape[1:]),
                "names": IMAGE_NAMES,
            }
            keymap[name] = key
    offset = 0
    for key, names in STATE_LAYOUT:
        keymap[f"{STATE}[{offset}:{offset + len(names)}]"] = key
        offset += len(names)
    features[STATE] = {
        "dtype": "float32",
        "shape": (offset,),
        "names": [n for _, names in STATE_LAYOUT for n in names],
    }
    features[ACTION] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)}
    keymap[ACTION] = ACTION
    taken = set(keymap.values())
    for key in store.keys:
        a = store.array(key)
        if key in taken or a.ndim > 2 or np.dtype(a.dtype).kind not in "fiub":
            if key not in taken:
                log.warning("%s: %s %s %s is not exported", store.name, key, a.shape, a.dtype)
            continue
        dims = int(a.shape[1]) if a.ndim == 2 else 1
        name = EXTRA_PREFIX + key
        features[name] = {
            "dtype": np.dtype(a.dtype).name,
            "shape": (dims,),
            "names": _extra_names(key, dims),
        }
        keymap[name] = key
    return features, keymap


def _slice(spec) -> tuple[str, slice | None]:
    """A key-map entry -> (lerobot key, slice of its last axis or None)."""
    m = _MAP_RE.match(spec)
    if m is None:
        raise ConfigError(f"{spec!r} is not KEY or KEY[start:stop]")
    if m["start"] is None:
        return m["key"], None
    return m["key"], slice(int(m["start"] or 0), int(m["stop"]) if m["stop"] else None)


def export_store(
    store_path: str | os.PathLike,
    out: str | os.PathLike,
    repo_id: str | None = None,
    video: bool = False,
    fps: float | None = None,
    robot_type: str | None = None,
) -> ExportReport:
    """Write every committed episode of the store as a LeRobotDataset at `out` (a new folder).

    Written into a temporary sibling and renamed at the end: an interrupted export leaves nothing.
    """
    out = Path(out)
    if out.exists():
        raise DatasetError(f"{out}: already exists (LeRobot writes a new dataset folder)")
    if not out.parent.is_dir():
        raise DatasetError(f"{out.parent}: no such directory")
    with EpisodeStore(store_path) as store:
        if store.n_episodes == 0:
            raise DatasetError(f"{store.name}: the store has no episodes")
        rate = store_fps(store, fps)
        features, keymap = store_features(store, video)
        derived = ACTION not in store
        actions = derive_actions(store) if derived else None
        metas = [store.episode_meta(i) for i in range(store.n_episodes)]
        if robot_type is None:
            sim = all(m.get("source") == "sim-expert" for m in metas)
            robot_type = "gelfusion_sim_gripper" if sim else None
        repo_id = repo_id or f"local/{Path(store.path).stem}"
        if video:  # SVT-AV1 prints its whole configuration per video unless told errors only
            os.environ.setdefault("SVT_LOG", "1")
        columns = {spec: _slice(spec) for spec in keymap}
        with atomic_path(out, keep_suffix=False) as tmp:
            ds = LeRobotDataset.create(
                repo_id=repo_id,
                fps=rate,
                features=features,
                root=tmp,
                robot_type=robot_type,
                use_videos=video,
                video_backend=video_backend(),
            )
            for i in range(store.n_episodes):
                start, stop = store.episode_bounds(i)
                ep = store.get_episode(i)
                if derived:
                    ep[ACTION] = actions[start:stop]
                state = np.concatenate(
                    [ep[k].astype(np.float32, copy=False) for k, _ in STATE_LAYOUT], axis=-1
                )
                task = str(metas[i].get("task") or "") or "unspecified"
                for t in range(stop - start):
                    frame = {"task": task, STATE: state[t]}
                    for spec, (name, _) in columns.items():
                        if name == STATE:
                            continue
                        value = ep[keymap[spec]][t]
                        if features[name]["dtype"] not in ("image", "video"):
                            value = np.asarray(value, dtype=features[name]["dtype"]).reshape(
                                features[name]["shape"]
                            )
                        frame[name] = value
                    ds.add_frame(frame)
                # In-process encoding: LeRobot's per-camera process pool forks a threaded process.
                ds.save_episode(parallel_encoding=False)
            ds.finalize()
            write_json_atomic(
                tmp / SIDECAR,
                {
                    "format": SIDECAR_FORMAT,
                    "source_store": store.name,
                    "keys": keymap,
                    "derived_action": derived,
                    "episodes": metas,
                },
            )
        log.info("exported %d episodes to %s", store.n_episodes, out)
        return ExportReport(
            out, store.n_episodes, store.n_frames, rate, video, sorted(features), derived
        )


# ---------------------------------------------------------------------------------------- import


@dataclass
class ImportReport:
    """What `import_lerobot` wrote, and which LeRobot features it left out."""

    out: Path
    episodes: int
    frames: int
    keys: dict[str, str]  # store key -> lerobot key it came from
    ignored: list[str] = field(default_factory=list)


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0][:200]}" if text else type(e).__name__


def check_lerobot_root(root: str | os.PathLike) -> dict:
    """The dataset's info.json, after checking that every file LeRobot needs is on disk."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such LeRobot dataset folder")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{root}: meta/info.json is missing (not a LeRobot dataset)")
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{info_path}: not JSON ({e})") from None
    if not isinstance(info, dict):
        raise DatasetError(f"{info_path}: expected a JSON object")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetError(
            f"{root}: codebase_version {version or 'missing'}; only LeRobot v3.x datasets are read "
            "(convert older ones with lerobot's v2.1 -> v3.0 script)"
        )
    for field_ in ("fps", "features", "total_episodes", "total_frames"):
        if field_ not in info:
            raise DatasetError(f"{info_path}: field {field_!r} is missing")
    if not isinstance(info["features"], dict):
        raise DatasetError(f"{info_path}: 'features' is not an object")
    if not (root / "meta" / "tasks.parquet").is_file():
        raise DatasetError(f"{root}: meta/tasks.parquet is missing")
    if not any((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        raise DatasetError(f"{root}: meta/episodes/chunk-*/file-*.parquet is missing")
    if not any((root / "data").glob("chunk-*/file-*.parquet")):
        raise DatasetError(f"{root}: data/chunk-*/file-*.parquet is missing")
    for key, ft in info["features"].items():
        is_video = isinstance(ft, dict) and ft.get("dtype") == "video"
        if is_video and not any((root / "videos" / key).glob("chunk-*/file-*.mp4")):
            raise DatasetError(f"{root}: videos/{key}/chunk-*/file-*.mp4 is missing")
    return info


def parse_maps(maps: list[str] | None) -> dict[str, str]:
    """['LEROBOT_KEY[=a:b]=STORE_KEY', ...] -> {lerobot spec: store key} (spec may hold [a:b])."""
    out = {}
    for text in maps or []:
        if "=" not in text:
            raise ConfigError(f"--map {text!r} must look like LEROBOT_KEY=STORE_KEY")
        spec, store_key = (s.strip() for s in text.rsplit("=", 1))
        if not spec or not store_key:
            raise ConfigError(f"--map {text!r}: empty key")
        _slice(spec)
        out[spec] = store_key
    return out


def _default_map(info: dict, sidecar: dict | None) -> dict[str, str]:
    """Lerobot spec -> store key for datasets in this module's convention (or its sidecar)."""
    if sidecar is not None and isinstance(sidecar.get("keys"), dict):
        return dict(sidecar["keys"])
    features = info["features"]
    out = {lk: sk for sk, lk in IMAGE_FEATURES.items() if lk in features}
    state = features.get(STATE)
    expected = [n for _, names in STATE_LAYOUT for n in names]
    if state is not None and list(state.get("names") or []) == expected:
        offset = 0
        for key, names in STATE_LAYOUT:
            out[f"{STATE}[{offset}:{offset + len(names)}]"] = key
            offset += len(names)
    if ACTION in features and tuple(features[ACTION].get("shape", ())) == (ACTION_DIM,):
        out[ACTION] = ACTION
    for lk in features:
        if lk.startswith(EXTRA_PREFIX):
            out[lk] = lk[len(EXTRA_PREFIX) :]
    return out


def required_store_keys(preset: str, size: str = "small") -> tuple[str, ...]:
    """The store keys that training `preset` reads (images the policy sees and the poses)."""
    from gelfusion.config import load_preset

    policy = load_preset(preset, size).policy
    return (*policy.image_shapes, *(k for k, _ in STATE_LAYOUT))


def _check_shapes(name: str, keymap: dict[str, str], features: dict) -> None:
    """Each mapped column (or slice) must fit the schema's per-frame shape and kind."""
    for spec, store_key in keymap.items():
        key, sl = _slice(spec)
        if key not in features:
            raise DatasetError(
                f"{name}: --map {spec}={store_key}: the dataset has no feature {key!r} "
                f"(it has: {', '.join(sorted(features))})"
            )
        ft = features[key]
        shape = tuple(ft.get("shape") or ())
        if sl is not None:
            if len(shape) != 1:
                raise DatasetError(f"{name}: {key} has shape {shape}; [a:b] slices need a vector")
            shape = (len(range(shape[0])[sl]),)
        spec_ = SCHEMA.get(store_key)
        if spec_ is None:
            continue
        if ft.get("dtype") in ("image", "video"):
            if len(spec_.shape) != 3:
                raise DatasetError(f"{name}: {spec} is an image, {store_key} is {spec_.describe()}")
            continue
        want = spec_.shape if spec_.shape else (1,)
        if shape != want:
            raise DatasetError(
                f"{name}: {spec} has {shape[0] if len(shape) == 1 else shape} values per frame, "
                f"{store_key} needs {want[0] if len(want) == 1 else want}"
            )


def _column(table, key: str) -> np.ndarray:
    """One column of a pyarrow table as numpy in its stored dtype; vectors become (N, d)."""
    col = table.column(key).combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
        return np.asarray(col.flatten()).reshape(len(col), -1)
    return col.to_numpy(zero_copy_only=False)


def _hwc_uint8(images) -> np.ndarray:
    """PIL images, or (N, 3, H, W) uint8 tensors from the video decoder -> (N, H, W, 3) uint8."""
    if hasattr(images, "permute"):
        return images.permute(0, 2, 3, 1).contiguous().numpy()
    return np.stack([np.asarray(im.convert("RGB")) for im in images])


def import_lerobot(
    root: str | os.PathLike,
    out: str | os.PathLike,
    maps: list[str] | None = None,
    preset: str | None = "gelfusion",
    repo_id: str | None = None,
) -> ImportReport:
    """Read a local LeRobotDataset v3 with LeRobot's reader into a new EpisodeStore at `out`.

    `maps` add to (or override) the default key map, e.g. 'observation.images.top=camera0_rgb' or
    'observation.state[0:3]=robot0_eef_pos'. `preset` names the policy the store is for: the
    keys it needs must be mapped (None skips that check).
    """
    root, out = Path(root), Path(out)
    info = check_lerobot_root(root)
    sidecar = None
    if (root / SIDECAR).is_file():
        try:
            sidecar = json.loads((root / SIDECAR).read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{root / SIDECAR}: not JSON ({e})") from None
    features = info["features"]
    user = parse_maps(maps)
    keymap = {s: k for s, k in _default_map(info, sidecar).items() if k not in user.values()}
    keymap.update(user)
    if len(set(keymap.values())) != len(keymap):
        dup = sorted({k for k in keymap.values() if list(keymap.values()).count(k) > 1})
        raise ConfigError(f"two LeRobot keys map to the same store key {dup[0]!r}")
    _check_shapes(root.name, keymap, features)
    if preset is not None:
        need = [k for k in required_store_keys(preset) if k not in keymap.values()]
        if need:
            raise DatasetError(
                f"{root.name}: the {preset} preset needs {', '.join(need)}, which no feature of the "
                f"dataset maps to (it has: {', '.join(sorted(features))}); add --map LEROBOT_KEY={need[0]}"
            )
    if out.exists():
        raise DatasetError(f"{out}: already exists")
    repo_id = repo_id or f"local/{root.name}"
    backend = video_backend()
    try:
        with offline():
            ds = LeRobotDataset(repo_id, root=root, video_backend=backend)
            hf = ds.hf_dataset.with_format(None)
    except Exception as e:  # LeRobot's own checks (timestamps, schema, parquet): one line
        raise DatasetError(f"{root}: LeRobot cannot read it ({_first_line(e)})") from None
    try:
        arrow = hf.with_format("arrow")[:]  # exact dtypes (the numpy format casts to float32)
        episode_index = _column(arrow, "episode_index")
        frame_index = _column(arrow, "frame_index")
        task_index = _column(arrow, "task_index")
        lerobot_ts = _column(arrow, "timestamp").astype(np.float64)
    except (KeyError, ValueError) as e:
        raise DatasetError(
            f"{root}: data parquet lacks LeRobot's index columns ({_first_line(e)})"
        ) from None
    tasks = {int(i): str(t) for t, i in zip(ds.meta.tasks.index, ds.meta.tasks["task_index"])}
    episodes = sorted(set(episode_index.tolist()))
    if len(episodes) != info["total_episodes"] or len(episode_index) != info["total_frames"]:
        raise DatasetError(
            f"{root}: info.json says {info['total_episodes']} episodes / {info['total_frames']} "
            f"frames, the data files hold {len(episodes)} / {len(episode_index)}"
        )
    ep_metas = (sidecar or {}).get("episodes") or []
    if len(ep_metas) != len(episodes):
        ep_metas = [{}] * len(episodes)
    columns = {spec: _slice(spec) for spec in keymap}
    numeric = sorted(
        {key for key, _ in columns.values() if features[key]["dtype"] not in ("image", "video")}
    )
    table = arrow.select(numeric) if numeric else None
    with atomic_path(out, keep_suffix=False) as tmp:
        store = EpisodeStore.create(tmp)
        try:
            for e_pos, e in enumerate(episodes):
                rows = np.flatnonzero(episode_index == e)
                rows = rows[np.argsort(frame_index[rows], kind="stable")]
                if len(rows) != int(frame_index[rows].max()) + 1:
                    raise DatasetError(f"{root}: episode {e} has gaps in its frame_index")
                values = table.take(rows) if table is not None else None
                episode = {}
                for spec, (key, sl) in columns.items():
                    store_key = keymap[spec]
                    dtype = features[key]["dtype"]
                    if dtype == "image":
                        episode[store_key] = _hwc_uint8(hf.select(rows.tolist())[key])
                    elif dtype == "video":
                        episode[store_key] = _decode_episode_video(
                            ds, root, e, key, lerobot_ts[rows], backend
                        )
                    else:
                        v = _column(values, key)
                        v = v.reshape(len(rows), -1) if v.ndim == 1 else v
                        episode[store_key] = v[:, sl] if sl is not None else v
                        if store_key in SCHEMA and SCHEMA[store_key].shape == ():
                            episode[store_key] = episode[store_key].reshape(len(rows))
                if TIMESTAMP not in episode:
                    episode[TIMESTAMP] = lerobot_ts[rows]
                if TIMESTAMP in episode:
                    episode[TIMESTAMP] = np.asarray(episode[TIMESTAMP], np.float64).reshape(
                        len(rows)
                    )
                meta = EpisodeMeta(
                    task=tasks.get(int(task_index[rows[0]]), ""), source=f"lerobot:{repo_id}"
                )
                for k in META_DTYPES:
                    if k in ep_metas[e_pos]:
                        setattr(meta, k, ep_metas[e_pos][k])
                store.append_episode(episode, meta)
            n_eps, n_frames = store.n_episodes, store.n_frames
        finally:
            store.close()
    used = {key for key, _ in columns.values()}
    ignored = sorted(
        k
        for k in features
        if k not in used
        and k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    )
    if ignored:
        log.info("%s: not imported: %s", root.name, ", ".join(ignored))
    return ImportReport(out, n_eps, n_frames, {v: k for k, v in keymap.items()}, ignored)


def _decode_episode_video(
    ds, root: Path, episode: int, key: str, timestamps: np.ndarray, backend: str
) -> np.ndarray:
    """All frames of one episode's video in one pass (LeRobot's decoder), (N, H, W, 3) uint8."""
    ep = ds.meta.episodes[int(episode)]
    start = float(ep[f"videos/{key}/from_timestamp"])
    path = root / ds.meta.get_video_file_path(int(episode), key)
    try:
        frames = decode_video_frames(
            path,
            [start + float(t) for t in timestamps],
            ds.tolerance_s,
            backend,
            return_uint8=True,
        )
    except Exception as e:
        raise DatasetError(f"{path}: cannot decode ({_first_line(e)})") from None
    return _hwc_uint8(frames)
