"""Where the wrist encoder puts the target hole, frame by frame and remembered.

    python benchmarks/hole_estimate.py --encoders E.safetensors --data STORE [--episodes 40] \
        [field=value ...]

The encoder file's label head (`gelfusion.models.label_head`) reads the hole's centre in the TCP
frame from each wrist frame of a store's insertion episodes; with the recorded TCP pose that is a
point in the world, where the hole does not move. The table gives, by the TCP's xy distance to the
hole (as `hole_occlusion.py` bins it), the median xy error of the frame's own estimate, of the mean
of every estimate since the episode began and of their median: how much a policy that remembered
what it saw could know, against the two frames the paper's policy observes. The frame's error over
the distance says how much direction the frame gives: 1 is no better than "the hole is at the
TCP".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gelfusion import schema  # noqa: E402
from gelfusion.collect import store_scenarios  # noqa: E402
from gelfusion.config import load_preset  # noqa: E402
from gelfusion.data.episodes import EpisodeStore  # noqa: E402
from gelfusion.data.transforms import ImageTransform  # noqa: E402
from gelfusion.errors import CheckpointError, ConfigError, DatasetError  # noqa: E402
from gelfusion.geometry import axis_angle_to_matrix  # noqa: E402
from gelfusion.models.encoder_file import read_label_head  # noqa: E402
from gelfusion.models.policy import GelFusionPolicy  # noqa: E402
from gelfusion.pretrain import training_augmentation, transformed_images  # noqa: E402
from gelfusion.sim.tasks.insertion.judge import InsertionProgress  # noqa: E402

BINS_MM = (0, 5, 10, 20, 40, 100, 250, 600, np.inf)


HOLE = ("hole_x", "hole_y", "hole_z")
NEAR = ("hole_near_x", "hole_near_y", "hole_z")  # the xy asked only over and beside the hole


@torch.no_grad()
def world_estimates(policy, head, transform, ep: dict, labels=HOLE) -> np.ndarray:
    """(T, 2) the hole's world xy as the label head reads each frame of episode `ep` (`labels`:
    the head's columns of the hole in the TCP frame)."""
    feats = torch.cat(
        [
            policy.vision.encode_frames(
                transformed_images(transform, ep[schema.CAMERA][i : i + 256], False)
            )
            for i in range(0, len(ep[schema.CAMERA]), 256)
        ]
    )
    out = head(feats).double()  # (T, V) TCP frame
    in_tcp = out[:, [head.index(n) for n in labels]]  # (T, 3)
    R = axis_angle_to_matrix(torch.as_tensor(ep[schema.EEF_ROT]).double())  # (T, 3, 3)
    world = torch.einsum("tij,tj->ti", R, in_tcp) + torch.as_tensor(ep[schema.EEF_POS]).double()
    return world[:, :2].numpy()


def distance_bins(dist_mm: np.ndarray):
    """(name, mask) of each `BINS_MM` bin that holds a frame of `dist_mm`, nearest first."""
    for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:]):
        sel = (dist_mm >= lo) & (dist_mm < hi)
        if sel.any():
            yield (f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"{lo:g}+"), sel


def running(est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2) -> the mean and the median of estimates 0..t, per frame t."""
    mean = np.cumsum(est, axis=0) / np.arange(1, len(est) + 1)[:, None]
    median = np.stack([np.median(est[: t + 1], axis=0) for t in range(len(est))])
    return mean, median


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--encoders", required=True, help="a `gelfusion pretrain` file")
    p.add_argument("--data", required=True, help="an insertion store `gelfusion collect` wrote")
    p.add_argument("--episodes", type=int, default=40, help="the store's first N episodes")
    p.add_argument(
        "--near",
        action="store_true",
        help="read hole_near_x/y, the labels asked only over and beside the hole (their far rows"
        " are outside what they were trained on)",
    )
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="field=value",
        help="preset overrides the encoder was pretrained with (policy.vision.resnet_width=32)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        head = read_label_head(args.encoders)
        labels = NEAR if args.near else HOLE
        if not set(labels) <= set(head.names):
            lacks = ", ".join(sorted(set(labels) - set(head.names)))
            raise CheckpointError(
                f"{args.encoders}: its label head has no {lacks} (labels {', '.join(head.names)})"
            )
        exp = load_preset(
            "vision_only",
            "small",
            [*args.overrides, f"policy.encoders={args.encoders}"],
            task="insertion",
        )
        policy = GelFusionPolicy(exp.policy).eval()
        store = EpisodeStore(args.data)
        scenarios = store_scenarios(store, task="insertion")
    except (CheckpointError, ConfigError, DatasetError) as e:
        raise SystemExit(f"error: {e}") from None
    transform = ImageTransform(schema.CAMERA, training_augmentation(exp))
    n = min(args.episodes, len(scenarios))
    rows = []  # distance mm; frame, running-mean, running-median errors mm; frame error / distance
    for i in range(n):
        ep = store.get_episode(i, [schema.CAMERA, schema.EEF_POS, schema.EEF_ROT])
        hole = np.asarray(InsertionProgress.start(scenarios[i]).target)
        est = world_estimates(policy, head, transform, ep, labels)
        mean, median = running(est)
        dist = np.linalg.norm(ep[schema.EEF_POS][:, :2] - hole, axis=1) * 1000
        errs = [np.linalg.norm(x - hole, axis=1) * 1000 for x in (est, mean, median)]
        ratio = errs[0] / np.maximum(dist, 1.0)  # 1: no better than "the hole is at the TCP"
        rows.append(np.stack([dist, *errs, ratio], axis=1))
    table = np.concatenate(rows)
    print(
        f"{args.data}: {n} episodes, {len(table)} frames; the hole's world xy error, median mm "
        f"(encoder {args.encoders}, labels {', '.join(labels)})"
    )
    print(
        "| TCP to hole (xy, mm) | frames | this frame | this frame / the distance | "
        "mean since the start | median since the start |"
    )
    print("|---|---|---|---|---|---|")
    for name, sel in distance_bins(table[:, 0]):
        med = np.median(table[sel, 1:], axis=0)
        print(
            f"| {name} | {int(sel.sum())} | {med[0]:.1f} | {med[3]:.2f} | {med[1]:.1f} | "
            f"{med[2]:.1f} |"
        )
    med = np.median(table[:, 1:], axis=0)
    print(f"| all | {len(table)} | {med[0]:.1f} | {med[3]:.2f} | {med[1]:.1f} | {med[2]:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
