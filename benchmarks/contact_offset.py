"""How well the contact channel F_con tells where a carried peg sits along the pads.

    python benchmarks/contact_offset.py --data STORE --policy RUN/policy [--every 5]

On an insertion store collected with `gelfusion collect --grasp-offset M` (the expert closes up to
M beside the peg's centre), the peg stands at its scenario's position until the fingers close, so
the in-hand offset is the peg's xy minus the TCP's at the first frame where both pads touch it
(the world axes are the TCP frame's: the gripper keeps its orientation; along the pads is world
x). F_con is computed as the policy computes it (its evaluation transform, its fitted no-contact
gel and threshold) on the highest carried frame of each episode. A line through the pads'
centroids, (u_left - u_right) / 2, is fitted on the first half of the episodes and scored on the
rest, along the pads and across them (the fingers then push the peg onto the TCP: a control).
Episodes whose close is not near their planned scenario's peg (a slot the collection replaced)
are left out. Figures: results/insertion/investigation.md, section 18.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from gelfusion.data.episodes import EpisodeStore
from gelfusion.data.transforms import Augmentation, ImageTransform, resize_frames
from gelfusion.machine import describe
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import EEF_POS, GEL_LEFT, GEL_RIGHT
from gelfusion.sim.tasks.insertion.scenarios import train_scenarios
from gelfusion.tactile import contact_geometry

HELD_AREA = 0.02  # fraction of a pad pressed: the peg is between the fingers
PLANNED_PEG = 0.010  # m: a close further than this from the planned peg is a replaced slot


def contact_track(policy: GelFusionPolicy, frames: dict, crop_ratio: float) -> np.ndarray:
    """(T, 2, 3): F_con of both pads over an episode's frames, as the policy computes it."""
    out = []
    for i, key in enumerate((GEL_LEFT, GEL_RIGHT)):
        transform = ImageTransform(key, Augmentation(crop_ratio=crop_ratio))
        x = transform(resize_frames(frames[key], policy.config.tactile_shape), train=False)
        background = policy.contact_background[i]
        out.append(contact_geometry(x, background, policy.config.contact_threshold).numpy())
    return np.stack(out, axis=1)


def episode_row(policy, store: EpisodeStore, i: int, peg_xy: np.ndarray, crop_ratio: float):
    """(in-hand offset xy in m, centroid difference) of episode i, or None if it does not apply."""
    ep = store.get_episode(i)
    con = contact_track(policy, ep, crop_ratio)  # (T, 2, 3)
    held = (con[:, 0, 0] > HELD_AREA) & (con[:, 1, 0] > HELD_AREA)
    if held.sum() < 5:
        return None
    first = int(np.argmax(held))
    offset = peg_xy - ep[EEF_POS][first, :2]
    if np.linalg.norm(offset) > PLANNED_PEG:
        return None
    held_frames = np.flatnonzero(held)
    carried = held_frames[np.argmax(ep[EEF_POS][held_frames, 2])]  # the highest held frame
    return offset, (con[carried, 0, 1] - con[carried, 1, 1]) / 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="an insertion store (gelfusion collect)")
    ap.add_argument("--policy", required=True, help="a policy trained with policy.use_contact")
    ap.add_argument("--every", type=int, default=5, help="use every k-th episode")
    args = ap.parse_args()
    t0 = time.perf_counter()
    policy = GelFusionPolicy.from_pretrained(args.policy)
    if not policy.config.use_contact:
        ap.error(f"--policy {args.policy}: trained without policy.use_contact (no fitted gel)")
    trained = json.loads((Path(args.policy) / "config.json").read_text())
    crop_ratio = float(trained.get("data", {}).get("crop_ratio", 0.95))  # its evaluation crop
    store = EpisodeStore(args.data)
    collect = dict(store.root.attrs.get("gelfusion_collect", {}))
    if collect.get("task") != "insertion":
        ap.error(f"--data {args.data}: not an insertion collection (attrs: {collect or 'none'})")
    planned = train_scenarios(store.n_episodes, seed=int(collect.get("seed", 0)))
    rows = []
    with torch.no_grad():
        for i in range(0, store.n_episodes, args.every):
            row = episode_row(policy, store, i, np.asarray(planned[i].peg_xy), crop_ratio)
            if row is not None:
                rows.append((*row[0], row[1]))
    a = np.array(rows)
    half = len(a) // 2
    print(
        f"{args.data}: {len(a)} of {len(range(0, store.n_episodes, args.every))} episodes "
        f"(grasp offset {collect.get('grasp_offset', 0)} m), fit on {half}, scored on "
        f"{len(a) - half}; {describe()}, "
        f"{time.perf_counter() - t0:.0f} s\n"
    )
    print("| in-hand offset | fit | r (scored) | RMSE (scored) | spread (scored) |")
    print("|---|---|---|---|---|")
    d = a[:, 2]
    across = "across the pads (y; the closing fingers then centre it)"
    for col, name in ((0, "along the pads (x)"), (1, across)):
        y = a[:, col]
        slope, bias = np.polyfit(d[:half], y[:half], 1)
        pred = slope * d[half:] + bias
        r = np.corrcoef(d[half:], y[half:])[0, 1]
        rmse = np.sqrt(np.mean((pred - y[half:]) ** 2)) * 1000
        spread = y[half:].std() * 1000
        print(
            f"| {name} | {slope * 1000:.1f} mm per unit + {bias * 1000:.2f} mm | {r:.3f} | "
            f"{rmse:.2f} mm | {spread:.2f} mm |"
        )


if __name__ == "__main__":
    main()
