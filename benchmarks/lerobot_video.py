"""What LeRobot's AV1 video storage (`gelfusion export --video`) does to the dynamic channel F_dyn.

Two GelSight sources go through export (video) and import, and F_dyn (gelfusion/tactile.py,
binarized |grey difference| > 15/255, mean and variance per frame pair) is computed on the frames
before and after:
- real: the fixture frames of a real GelSight (tests/fixtures/gelsight-real), as a sequence that
  alternates the no-contact background (repeated: true F_dyn 0) and the ten presses, at the
  sensor's 480x640 and shrunk to the small preset's 64x64;
- sim: two scripted-expert wiping episodes of the simulated GelSight (64x64, collected here).
It prints a markdown table (the one in results/lerobot_video.md) and the machine.

    /work/venv312/bin/python benchmarks/lerobot_video.py [--sim-store PATH]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np

from gelfusion.data import lerobot as bridge
from gelfusion.data.episodes import EpisodeMeta, EpisodeStore
from gelfusion.machine import describe
from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT, GRIPPER, TIMESTAMP
from gelfusion.tactile import DEFAULT_DIFF_THRESHOLD, binarized_difference, dynamic_features

FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "gelsight-real"


def real_sequence(size: tuple[int, int] | None) -> np.ndarray:
    """(N, H, W, 3) uint8: bg, bg, press_0, press_0, bg, bg, press_1, press_1, ... bg."""

    def load(name):
        img = cv2.cvtColor(cv2.imread(str(FIXTURE / name)), cv2.COLOR_BGR2RGB)
        return img if size is None else cv2.resize(img, size[::-1], interpolation=cv2.INTER_AREA)

    presses = json.loads((FIXTURE / "presses.json").read_text())["presses"]
    bg = load("background.png")
    frames = []
    for p in presses:
        frames += [bg, bg, load(p["file"]), load(p["file"])]
    return np.stack(frames + [bg])


def store_from_frames(path: Path, frames: np.ndarray) -> Path:
    """One episode whose gel images are `frames` (both sides), with still poses, at 10 Hz."""
    n = len(frames)
    store = EpisodeStore.create(path)
    store.append_episode(
        {
            GEL_LEFT: frames,
            GEL_RIGHT: frames[:, :, ::-1].copy(),
            CAMERA: np.zeros((n, 32, 32, 3), np.uint8),
            EEF_POS: np.zeros((n, 3), np.float32),
            EEF_ROT: np.zeros((n, 3), np.float32),
            GRIPPER: np.zeros((n, 1), np.float32),
            TIMESTAMP: np.arange(n) / 10.0,
        },
        EpisodeMeta(task="fixture", source="real-gelsight-fixture"),
    )
    store.close()
    return path


def sim_store(path: Path) -> Path:
    from gelfusion.cli import main

    if main(["collect", "--task", "wipe", "--episodes", "2", "--out", str(path), "--no-progress"]):
        raise SystemExit("collect failed")
    return path


def measure(store_path: Path, work: Path) -> dict:
    """F_dyn before vs after the AV1 round trip, over every consecutive pair of both gel streams."""
    out = work / (store_path.stem + "_av1")
    bridge.export_store(store_path, out, video=True)
    back = bridge.import_lerobot(out, work / (store_path.stem + "_back.zarr"), preset=None)
    rows = {"err_mean": [], "true_mean": [], "flip": [], "still_fp": [], "psnr": []}
    with EpisodeStore(store_path) as a, EpisodeStore(back.out) as b:
        for key in (GEL_LEFT, GEL_RIGHT):
            for e in range(a.n_episodes):
                s, t = a.episode_bounds(e)
                x, y = a.read(key, s, t), b.read(key, s, t)
                fx, fy = dynamic_features(x), dynamic_features(y)  # (N-1, 2)
                rows["err_mean"].append(np.abs(fx[:, 0] - fy[:, 0]))
                rows["true_mean"].append(fx[:, 0])
                bx = binarized_difference(x[:-1], x[1:], DEFAULT_DIFF_THRESHOLD)
                by = binarized_difference(y[:-1], y[1:], DEFAULT_DIFF_THRESHOLD)
                rows["flip"].append((bx != by).reshape(len(bx), -1).mean(1))
                still = np.all(x[:-1] == x[1:], axis=(1, 2, 3))  # identical frames: F_dyn 0
                rows["still_fp"].append(fy[still, 0])
                mse = np.mean((x.astype(np.float64) - y) ** 2)
                rows["psnr"].append(np.array([10 * np.log10(255**2 / max(mse, 1e-12))]))
    cat = {k: np.concatenate(v) for k, v in rows.items()}
    size = sum(f.stat().st_size for f in (out / "videos").rglob("*.mp4"))
    return {
        "pairs": len(cat["err_mean"]),
        "true_mean": float(np.mean(cat["true_mean"])),
        "err_mean": float(np.mean(cat["err_mean"])),
        "err_max": float(np.max(cat["err_mean"])),
        "rel_err": float(np.sum(cat["err_mean"]) / max(np.sum(cat["true_mean"]), 1e-12)),
        "flip": float(np.mean(cat["flip"])),
        "still_fp": float(np.max(cat["still_fp"])) if len(cat["still_fp"]) else float("nan"),
        "psnr": float(np.mean(cat["psnr"])),
        "mp4_bytes": int(size),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-store", type=Path, default=None, help="reuse a collected store")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        sources = {
            "real fixture, 480x640": store_from_frames(
                work / "real_full.zarr", real_sequence(None)
            ),
            "real fixture, 64x64": store_from_frames(
                work / "real_64.zarr", real_sequence((64, 64))
            ),
            "sim wipe, 64x64 (2 episodes)": args.sim_store or sim_store(work / "sim.zarr"),
        }
        print(f"machine: {describe()}\n")
        print(
            "| source | frame pairs | mean F_dyn (mean channel), original | mean abs error after AV1 "
            "| max abs error | error / signal | pixels whose binarized difference flips "
            "| max F_dyn on identical frames | PSNR (dB) | MP4 bytes |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        for name, path in sources.items():
            r = measure(path, work)
            print(
                f"| {name} | {r['pairs']} | {r['true_mean']:.4f} | {r['err_mean']:.4f} | "
                f"{r['err_max']:.4f} | {100 * r['rel_err']:.1f}% | {100 * r['flip']:.2f}% | "
                f"{r['still_fp']:.4f} | {r['psnr']:.1f} | {r['mp4_bytes']} |"
            )


if __name__ == "__main__":
    main()
