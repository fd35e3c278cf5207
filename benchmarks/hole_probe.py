"""Can the wrist encoder, trained on nothing else, read the hole from the frames near it?

    python benchmarks/hole_probe.py --data STORE [--radius 40] [--epochs 10] [field=value ...]

The policy's wrist encoder (as the preset builds it, from random init) and a regression head are
trained on the frames of an insertion store in which the TCP is within `--radius` mm (xy) of the
target hole, to give the hole's xy offset from the TCP; the split is by episode. This asks what
`gelfusion pretrain` cannot separate: whether the last centimetres are missing from the frames, or
drowned by the rest of the pretraining frames (most of them far from the hole). The table gives,
per epoch, the validation RMSE against the offsets' spread, and at the end by the TCP's distance to
the hole (`hole_estimate.py`'s bins) the median error and its ratio to the distance (1: no better
than "the hole is at the TCP"). A store with `gelfusion collect --hole-miss` holds many such frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from hole_estimate import distance_bins  # noqa: E402

from gelfusion import schema  # noqa: E402
from gelfusion.collect import store_scenarios  # noqa: E402
from gelfusion.config import load_preset  # noqa: E402
from gelfusion.data.episodes import EpisodeStore  # noqa: E402
from gelfusion.data.transforms import ImageTransform  # noqa: E402
from gelfusion.errors import ConfigError, DatasetError  # noqa: E402
from gelfusion.models.label_head import mlp  # noqa: E402
from gelfusion.models.vision_encoder import VisionEncoder  # noqa: E402
from gelfusion.pretrain import split_episodes, training_augmentation, transformed_images  # noqa: E402
from gelfusion.sim.tasks.insertion.judge import InsertionProgress  # noqa: E402

SCALE = 0.01  # m: the offsets are regressed in centimetres


def near_frames(store: EpisodeStore, radius_mm: float) -> tuple[np.ndarray, ...]:
    """Wrist frames with the TCP within `radius_mm` of the target hole: (N, H, W, 3) uint8, the
    hole's xy offset from the TCP (N, 2) m, and each frame's episode (N,)."""
    scenarios = store_scenarios(store, task="insertion")
    frames, offsets, episodes = [], [], []
    for i, sc in enumerate(scenarios):
        ep = store.get_episode(i, [schema.CAMERA, schema.EEF_POS])
        off = np.asarray(InsertionProgress.start(sc).target) - ep[schema.EEF_POS][:, :2]
        near = np.linalg.norm(off, axis=1) * 1000 < radius_mm
        frames.append(ep[schema.CAMERA][near])
        offsets.append(off[near].astype(np.float32))
        episodes.append(np.full(int(near.sum()), i))
    return np.concatenate(frames), np.concatenate(offsets), np.concatenate(episodes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="an insertion store `gelfusion collect` wrote")
    p.add_argument("--radius", type=float, default=40.0, help="mm (xy) of the hole (default 40)")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--val-ratio", type=float, default=0.2, help="episodes held out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", metavar="field=value", help="preset overrides")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    try:
        if not (args.radius > 0 and args.epochs >= 1 and 0 < args.val_ratio < 1):
            raise ConfigError(
                f"--radius={args.radius} must be > 0, --epochs={args.epochs} >= 1 and "
                f"--val-ratio={args.val_ratio} in (0, 1)"
            )
        exp = load_preset("vision_only", "small", list(args.overrides), task="insertion")
        store = EpisodeStore(args.data)
        frames, offsets, episode = near_frames(store, args.radius)
        train_ids, val_ids = split_episodes(store.n_episodes, args.val_ratio, args.seed)
        train, val = np.isin(episode, train_ids), np.isin(episode, val_ids)
        if not (train.any() and val.any()):
            raise DatasetError(
                f"{args.data}: {int(train.sum())} training and {int(val.sum())} validation frames "
                f"within {args.radius:g} mm of the hole; both need some (more episodes, or a "
                "store collected with --hole-miss)"
            )
    except (ConfigError, DatasetError) as e:
        raise SystemExit(f"error: {e}") from None
    policy = exp.policy
    encoder = VisionEncoder(policy.vision, policy.camera_shape, False)
    head = mlp(encoder.frame_dim, 256, 2)
    params = [*encoder.parameters(), *head.parameters()]
    opt = torch.optim.AdamW(params, lr=1e-3, weight_decay=0.01)
    transform = ImageTransform(schema.CAMERA, training_augmentation(exp))
    target = torch.from_numpy(offsets) / SCALE
    spread = 1000 * offsets[val].std(axis=0)
    print(
        f"{args.data}: {len(frames)} frames within {args.radius:g} mm of the hole, "
        f"{int(train.sum())} training ({len(train_ids)} episodes), {int(val.sum())} validation; "
        f"the offset's spread x / y {spread[0]:.1f} / {spread[1]:.1f} mm"
    )

    def predict(idx: np.ndarray) -> np.ndarray:
        encoder.eval(), head.eval()
        with torch.no_grad():
            out = [
                head(
                    encoder.encode_frames(
                        transformed_images(transform, frames[idx[k : k + 256]], False)
                    )
                )
                for k in range(0, len(idx), 256)
            ]
        return torch.cat(out).numpy() * SCALE

    rng = np.random.default_rng(args.seed)
    train_idx, val_idx = np.flatnonzero(train), np.flatnonzero(val)
    start = time.time()
    print("| epoch | seconds | train loss | validation RMSE x / y, mm |")
    print("|---|---|---|---|")
    for epoch in range(args.epochs):
        encoder.train(), head.train()
        losses = []
        for batch in np.array_split(rng.permutation(train_idx), max(1, len(train_idx) // 64)):
            images = transformed_images(transform, frames[batch], True)
            loss = torch.nn.functional.mse_loss(head(encoder.encode_frames(images)), target[batch])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        rmse = 1000 * np.sqrt(((predict(val_idx) - offsets[val_idx]) ** 2).mean(axis=0))
        print(
            f"| {epoch + 1} | {time.time() - start:.0f} | {np.mean(losses):.4f} | "
            f"{rmse[0]:.1f} / {rmse[1]:.1f} |"
        )
    err = 1000 * np.linalg.norm(predict(val_idx) - offsets[val_idx], axis=1)
    dist = 1000 * np.linalg.norm(offsets[val_idx], axis=1)
    print("| TCP to hole (xy, mm) | validation frames | error, median mm | error / distance |")
    print("|---|---|---|---|")
    for name, sel in distance_bins(dist):
        ratio = np.median(err[sel] / np.maximum(dist[sel], 1.0))
        print(f"| {name} | {int(sel.sum())} | {np.median(err[sel]):.1f} | {ratio:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
