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
    png = work / (store_path.stem + "_png")
    bridge.export_store(store_path, png, video=False)
    back = bridge.import_lerobot(out, work / (store_path.stem + "_back.zarr"), preset=None)
    before, after, flips, sq, n = [], [], [], 0.0, 0
    with EpisodeStore(store_path) as a, EpisodeStore(back.out) as b:
        for key in (GEL_LEFT, GEL_RIGHT):
            for e in range(a.n_episodes):
                s, t = a.episode_bounds(e)
                x, y = a.read(key, s, t), b.read(key, s, t)
                before.append(dynamic_features(x)[:, 0])  # mean channel of F_dyn, per pair
                after.append(dynamic_features(y)[:, 0])
                bx = binarized_difference(x[:-1], x[1:], DEFAULT_DIFF_THRESHOLD)
                by = binarized_difference(y[:-1], y[1:], DEFAULT_DIFF_THRESHOLD)
                flips.append((bx != by).reshape(len(bx), -1).mean(1))
                sq += float(np.sum((x.astype(np.float64) - y) ** 2))
                n += x.size
    fb, fa = np.concatenate(before), np.concatenate(after)
    moving = fb > 0
    mse = sq / n
    return {
        "pairs": len(fb),
        "moving": int(moving.sum()),
        "moving_after": int((fa > 0).sum()),
        "spurious": int(((fa > 0) & ~moving).sum()),
        "mean_before": float(fb[moving].mean()) if moving.any() else 0.0,
        "mean_after": float(fa[moving].mean()) if moving.any() else 0.0,
        "err_mean": float(np.mean(np.abs(fa - fb))),
        "err_max": float(np.max(np.abs(fa - fb))),
        "flip": float(np.mean(np.concatenate(flips))),
        "psnr": 10 * np.log10(255**2 / max(mse, 1e-12)),
        "mp4_bytes": sum(f.stat().st_size for f in (out / "videos").rglob("*.mp4")),
        "png_bytes": sum(f.stat().st_size for f in (png / "data").rglob("*.parquet")),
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
            "| source | frame pairs | pairs with F_dyn > 0: before / after AV1 (spurious) "
            "| mean F_dyn of those pairs: before / after | mean / max abs error of F_dyn "
            "| binarized-difference pixels flipped | PSNR | MP4 / PNG-parquet bytes |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for name, path in sources.items():
            r = measure(path, work)
            print(
                f"| {name} | {r['pairs']} | {r['moving']} / {r['moving_after']} ({r['spurious']}) | "
                f"{r['mean_before']:.4f} / {r['mean_after']:.4f} | "
                f"{r['err_mean']:.5f} / {r['err_max']:.4f} | {100 * r['flip']:.2f}% | "
                f"{r['psnr']:.1f} dB | {r['mp4_bytes']} / {r['png_bytes']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
