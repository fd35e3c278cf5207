"""How well frozen wrist features tell where an insertion demonstration will close the gripper.

    python benchmarks/encoder_probe.py --data STORE ENCODERS.safetensors [MORE.safetensors ...]

On every frame before a demonstration's close (`insertion_close.close_frame`), the target is the
grasp point's offset from the TCP in xy: the TCP's position at the close minus its position now
(the gripper keeps its orientation, so the world axes are the TCP frame's, up to sign). The
wrist features of each encoder file (the policy's evaluation transform) are fitted by a ridge
regression and by a small MLP on the first `--fit` episodes and scored on the next `--test`,
binned by the TCP's xy distance to the grasp point; "spread" is the RMSE of predicting each
bin's own mean offset (what a probe that only knows the distance would score). One table per
file, with the machine and the seconds. Figures: results/insertion/investigation.md, section 14.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
import torch
from insertion_close import close_frame

from gelfusion.config import load_preset
from gelfusion.data.episodes import EpisodeStore
from gelfusion.data.transforms import Augmentation, ImageTransform, resize_frames
from gelfusion.models.encoder_file import load_encoders
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import CAMERA, EEF_POS

BINS_MM = (0, 10, 20, 50, 100, np.inf)


def frames_and_offsets(store: EpisodeStore, episodes: range) -> tuple[np.ndarray, np.ndarray]:
    """Camera frames before each episode's close, (N, H, W, 3) uint8, and the grasp point's xy
    offset from the TCP, (N, 2) m."""
    images, offsets = [], []
    for i in episodes:
        ep = store.get_episode(i)
        c = close_frame(ep)
        pos = ep[EEF_POS][: c + 1]
        images.append(ep[CAMERA][:c])
        offsets.append(pos[c, :2] - pos[:c, :2])
    return np.concatenate(images), np.concatenate(offsets)


@torch.no_grad()
def features(path: str, task: str, images: np.ndarray, batch: int = 256) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, frame_dim) wrist features of the encoder file at `path`."""
    exp = load_preset("vision_only", "small", task=task)
    policy = GelFusionPolicy(exp.policy, load_pretrained=False)
    load_encoders(policy, path)
    vision = policy.vision.eval()
    transform = ImageTransform(CAMERA, Augmentation(crop_ratio=exp.data.crop_ratio))
    images = resize_frames(images, exp.policy.camera_shape)
    out = [
        vision.encode_frames(transform(images[i : i + batch], train=False))
        for i in range(0, len(images), batch)
    ]
    return torch.cat(out).numpy()


def ridge(x_fit, y_fit, x, lam: float = 1.0) -> np.ndarray:
    """Closed-form ridge on standardised features (bias unpenalised)."""
    mu, sd = x_fit.mean(0), x_fit.std(0) + 1e-6
    a = np.c_[(x_fit - mu) / sd, np.ones(len(x_fit))]
    reg = lam * np.eye(a.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(a.T @ a + reg, a.T @ y_fit)
    return np.c_[(x - mu) / sd, np.ones(len(x))] @ w


def mlp(x_fit, y_fit, x, seed: int = 0, epochs: int = 300) -> np.ndarray:
    """A 256-wide two-layer MLP, Adam with weight decay, full-batch; offsets in cm."""
    torch.manual_seed(seed)
    mu, sd = x_fit.mean(0), x_fit.std(0) + 1e-6
    xf = torch.as_tensor((x_fit - mu) / sd, dtype=torch.float32)
    yf = torch.as_tensor(y_fit * 100, dtype=torch.float32)
    net = torch.nn.Sequential(
        torch.nn.Linear(xf.shape[1], 256), torch.nn.GELU(), torch.nn.Linear(256, 2)
    )
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-2)
    for _ in range(epochs):
        loss = torch.nn.functional.mse_loss(net(xf), yf)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return net(torch.as_tensor((x - mu) / sd, dtype=torch.float32)).numpy() / 100


def table(y: np.ndarray, preds: dict[str, np.ndarray]) -> list[str]:
    dist = np.linalg.norm(y, axis=1) * 1000
    rows = [
        "| TCP-grasp distance | frames | "
        + " | ".join(f"{n} RMSE x / y" for n in preds)
        + " | spread x / y |",
        "|---" * (len(preds) + 3) + "|",
    ]
    rmse = lambda e: np.sqrt((e**2).mean(0)) * 1000  # noqa: E731
    for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:]):
        m = (dist >= lo) & (dist < hi)
        if m.sum() < 5:
            continue
        cells = [f"{a:.1f} / {b:.1f} mm" for a, b in (rmse(p[m] - y[m]) for p in preds.values())]
        sx, sy = rmse(y[m] - y[m].mean(0))
        name = f"{lo:g}-{hi:g} mm" if np.isfinite(hi) else f"over {lo:g} mm"
        rows.append(f"| {name} | {m.sum()} | " + " | ".join(cells) + f" | {sx:.1f} / {sy:.1f} mm |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("encoders", nargs="+", help="encoder files (gelfusion pretrain --out)")
    ap.add_argument("--data", required=True, help="an insertion store (gelfusion collect)")
    ap.add_argument("--fit", type=int, default=150, help="episodes to fit the probes on")
    ap.add_argument("--test", type=int, default=50, help="the next episodes, to score them on")
    args = ap.parse_args()
    store = EpisodeStore(args.data)
    if store.n_episodes < args.fit + args.test:
        ap.error(f"--data {args.data}: {store.n_episodes} episodes, --fit + --test needs more")
    x_img, y_fit = frames_and_offsets(store, range(args.fit))
    t_img, y = frames_and_offsets(store, range(args.fit, args.fit + args.test))
    print(
        f"{args.data}: {len(y_fit)} frames of {args.fit} episodes to fit, {len(y)} of "
        f"{args.test} to score; {platform.processor() or platform.machine()}, "
        f"{torch.get_num_threads()} torch threads"
    )
    for path in args.encoders:
        t0 = time.perf_counter()
        f_fit = features(path, "insertion", x_img)
        f = features(path, "insertion", t_img)
        preds = {"ridge": ridge(f_fit, y_fit, f), "MLP": mlp(f_fit, y_fit, f)}
        print(f"\n{Path(path).name} ({time.perf_counter() - t0:.0f} s)")
        print("\n".join(table(y, preds)))


if __name__ == "__main__":
    main()
