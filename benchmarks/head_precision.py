"""Insertion over the hole: is the diffusion head as precise as its own condition allows?

    python benchmarks/head_precision.py --policy RUN/policy --data STORE [--draws 4] [--out F.json]

On the store's validation episodes (the episode split the policy trained with) it takes the
windows where the peg is held over its hole: the TCP within 25 mm of the target hole in xy, the
gripper closed, the TCP above the insertion depth. There the demonstrated TCP xy at chunk steps 5
and 15 is compared with
- the head: the mean of `--draws` sampled chunks, and one draw;
- staying put: the current TCP (the demonstrated chunk holds still in most of these windows);
- a ridge regression of the demonstrated displacement on the head's own condition vector (fitted
  on the training episodes' windows of the same kind, alpha chosen on a quarter of their
  episodes): what a linear map of the condition tells.
Medians in mm over all these windows, those that move more than 2 mm by step 15, and the rest.
A head far above the ridge turns less of its condition into a position than a linear map does:
the limit is the head, not the features.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from gelfusion.collect import store_scenarios
from gelfusion.config import from_dict
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import DatasetError
from gelfusion.machine import describe
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import EEF_POS, GRIPPER
from gelfusion.sim.tasks.insertion.judge import InsertionProgress
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, PEG_HALF_LENGTH
from gelfusion.training.features import frame_feature_tables
from gelfusion.training.setup import build_datasets

NEAR = 0.025  # m: TCP to the target hole in xy
HELD = 0.03  # m: gripper width below which the peg is held (open 45 mm, closed on it ~18 mm)
MOVING = 0.002  # m: demonstrated displacement by step 15 that makes a window "moving"
STEPS = (5, 15)  # chunk steps compared
ALPHAS = (1.0, 10.0, 100.0, 1000.0)


def over_the_hole(ds, holes: np.ndarray, ep_of_frame: np.ndarray) -> np.ndarray:
    """Indices of the windows whose current frame holds the peg over its hole, above the box."""
    cur = ds.current
    pos, width = ds.lowdim[EEF_POS][cur], ds.lowdim[GRIPPER][cur, 0]
    near = np.linalg.norm(pos[:, :2] - holes[ep_of_frame[cur]], axis=1) < NEAR
    # the peg's bottom is 2 * PEG_HALF_LENGTH - 8 mm below a TCP that holds it; above the box top
    # less the first centimetre of the insertion
    above = pos[:, 2] > BOX_TOP + 2 * PEG_HALF_LENGTH - 0.008 - 0.03
    return np.flatnonzero(near & (width < HELD) & above)


def batches(ds, idx: np.ndarray, size: int = 256):
    for j in range(0, len(idx), size):
        items = [ds[int(i)] for i in idx[j : j + size]]
        obs = {k: torch.stack([b["obs"][k] for b in items]) for k in items[0]["obs"]}
        yield obs, torch.stack([b["action"] for b in items])


def encode(policy, ds, idx) -> list:
    """[(condition (b, d), reference, demonstrated actions (b, 16, 10), current TCP (b, 3))] per
    batch of the windows, each window's observation encoded once."""
    out = []
    for obs, action in batches(ds, idx):
        with torch.no_grad():
            cond, reference, _ = policy.encode_observation(obs)
        out.append((cond, reference, action.numpy(), obs[EEF_POS][:, -1].numpy()))
    return out


def condition_and_targets(encoded) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(condition (N, d), demonstrated actions (N, 16, 10), current TCP (N, 3)) of the windows."""
    conds = [cond.double().numpy() for cond, _, _, _ in encoded]
    _, _, actions, tcps = zip(*encoded, strict=True)
    return np.concatenate(conds), np.concatenate(actions), np.concatenate(tcps)


def head_chunks(policy, encoded, seed: int) -> np.ndarray:
    """(N, 16, 10) one sampled chunk per window, as absolute world actions."""
    generator = torch.Generator().manual_seed(seed)
    out = []
    for cond, reference, _, _ in encoded:
        with torch.no_grad():
            sample = policy.denoise(cond, generator)
            action = policy.normalizer.unnormalize("action", sample.float())
            out.append(policy._actions_from_model(action, reference).numpy())
    return np.concatenate(out)


def ridge(x_tr, y_tr, groups, x_te) -> tuple[np.ndarray, float]:
    """Standardised ridge with an intercept, alpha chosen on a quarter of the training episodes."""
    mu, sd = x_tr.mean(0), x_tr.std(0) + 1e-6
    xs, xt = (x_tr - mu) / sd, (x_te - mu) / sd
    ym = y_tr.mean(0)

    def fit(x, y, alpha):
        return np.linalg.solve(x.T @ x + alpha * np.eye(x.shape[1]), x.T @ (y - ym))

    inner = np.isin(groups, np.unique(groups)[::4])
    errs = [
        ((xs[inner] @ fit(xs[~inner], y_tr[~inner], a) + ym - y_tr[inner]) ** 2).mean()
        for a in ALPHAS
    ]
    alpha = ALPHAS[int(np.argmin(errs))]
    return xt @ fit(xs, y_tr, alpha) + ym, alpha


def medians(err_mm: np.ndarray, moving: np.ndarray) -> dict:
    return {
        "all": float(np.median(err_mm)),
        "moving": float(np.median(err_mm[moving])) if moving.any() else None,
        "still": float(np.median(err_mm[~moving])) if (~moving).any() else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="an exported policy dir (RUN/policy)")
    ap.add_argument("--data", required=True, help="the insertion store it was trained on")
    ap.add_argument("--draws", type=int, default=4, help="sampled chunks averaged per window")
    ap.add_argument("--out", help="write the figures as JSON here")
    args = ap.parse_args()
    t0 = time.perf_counter()
    torch.manual_seed(0)
    policy = GelFusionPolicy.from_pretrained(args.policy).eval()
    cfg = from_dict(json.loads((Path(args.policy) / "config.json").read_text()))
    store = EpisodeStore(args.data)
    try:  # the store's own scenarios, read before the feature cache; another task's is refused
        scenarios = store_scenarios(store, task="insertion")
    except DatasetError as e:
        ap.error(f"--data: {e}")
    holes = np.array([InsertionProgress.start(sc).target for sc in scenarios])
    train_ds, val_ds = build_datasets(cfg, Path(args.data))
    if val_ds is None:
        ap.error(f"--policy {args.policy}: trained without validation episodes (train.val_ratio=0)")
    if policy.config.freeze_encoders:  # the features the head trained on, cached once
        tables = frame_feature_tables(policy, train_ds, torch.device("cpu"))
        for ds in (train_ds, val_ds):
            ds.attach_features(tables)
    ends = np.asarray(store.episode_ends)
    ep_of_frame = np.searchsorted(ends, np.arange(ends[-1]), side="right")
    tr, va = (over_the_hole(ds, holes, ep_of_frame) for ds in (train_ds, val_ds))
    if len(va) == 0 or len(tr) == 0:
        raise SystemExit(f"{args.data}: no windows hold the peg over its hole")
    x_tr, a_tr, p_tr = condition_and_targets(encode(policy, train_ds, tr))
    val_encoded = encode(policy, val_ds, va)
    x_va, a_va, p_va = condition_and_targets(val_encoded)
    chunks = np.stack([head_chunks(policy, val_encoded, seed) for seed in range(args.draws)])
    moving = np.linalg.norm(a_va[:, 15, :2] - p_va[:, :2], axis=1) > MOVING
    rows, alphas = {}, {}
    for step in STEPS:
        truth = a_va[:, step, :2]
        rows[f"head, mean of {args.draws} draws", step] = chunks.mean(0)[:, step, :2]
        rows["head, one draw", step] = chunks[0][:, step, :2]
        rows["stay put", step] = p_va[:, :2]
        pred, alphas[step] = ridge(
            x_tr, a_tr[:, step, :2] - p_tr[:, :2], ep_of_frame[train_ds.current[tr]], x_va
        )
        rows["ridge on the condition", step] = pred + p_va[:, :2]
        for key in [k for k in rows if k[1] == step]:
            rows[key] = medians(np.linalg.norm(rows[key] - truth, axis=1) * 1000, moving)
    print(f"# head precision over the hole: {args.policy}")
    print(f"- machine: {describe()}")
    print(
        f"- store: {args.data}; validation windows over the hole: {len(va)} ({moving.sum()} moving"
        f" > {MOVING * 1000:.0f} mm by step 15), training windows for the ridge: {len(tr)}"
    )
    print(
        f"- ridge alpha (step 5 / 15): {alphas[5]:g} / {alphas[15]:g}; {time.perf_counter() - t0:.0f} s"
    )
    print()
    print(
        "| TCP xy error, median mm | step 5: all | moving | still | step 15: all | moving | still |"
    )
    print("|---|---|---|---|---|---|---|")
    names = dict.fromkeys(k[0] for k in rows)
    for name in names:
        cells = [
            f"{v:.2f}" if v is not None else "-" for s in STEPS for v in rows[name, s].values()
        ]
        print(f"| {name} | " + " | ".join(cells) + " |")
    if args.out:
        payload = {
            "policy": args.policy,
            "data": args.data,
            "windows": int(len(va)),
            "moving": int(moving.sum()),
            "rows": {f"{name} @ {s}": rows[name, s] for name in names for s in STEPS},
        }
        Path(args.out).write_text(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
