"""Insertion on the rim: does the GelSight tell which way the hole is, and does the fusion listen?

    python benchmarks/insertion_touch.py --policy RUN/policy --episodes 60 --out touch.json
    python benchmarks/insertion_touch.py --policy RUN/policy --rim-dwell 5   # a held press

Runs the privileged-contact expert on contact-corrected training scenarios (scenario seed 5000 by
default, never the test set), where its coarse alignment lands the peg's tip 2.5-5 mm off the
hole and it must back off and shift (with `--rim-dwell N`, after holding the press for N steps, as
`gelfusion collect --rim-dwell` demonstrates it). At every control step it records the two GelSight frames,
the wrist frame, the expert's phase and the true offset from the peg's tip to the hole. Then:

- the fusion's attention on touch, W_T^l + W_T^r of the policy at `--policy`, per phase: in the
  paper the visual query turns to the tactile tokens at contact;
- linear probes (ridge, cross-validated by episode) of the offset to the hole from what each input
  holds at the rim frames (peg-box force above the expert's contact threshold, tip above the rim):
  the GelSight images' change since the lift (the sensor itself), the frozen tactile features
  (what the policy's head is given), the dynamic channel, the contact channel (for a policy
  trained with `policy.use_contact`), and the wrist features. A probe R2 near
  0 means the input does not carry the direction the correction needs;
- a contact probe: the same inputs told apart the rim frames from as many free frames less than
  12 mm above the box top (accuracy, chance 0.5): what knows that the peg is on the rim.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

from gelfusion.data.transforms import stack_observations
from gelfusion.models.policy import FEATURES, GelFusionPolicy
from gelfusion.schema import CAMERA, GEL_LEFT, GEL_RIGHT, IMAGE_KEYS
from gelfusion.sim.tasks import make_env, task_module
from gelfusion.sim.tasks.insertion.expert import TOUCH_DETECT
from gelfusion.sim.tasks.insertion.scene import BOX_TOP
from gelfusion.tactile import dynamic_features

GROUPS = {  # expert phase -> the row of the attention table
    "approach": "free space, open",
    "descend": "free space, open",
    "settle": "free space, open",
    "centre": "free space, open",
    "close": "grasping",
    "lift": "carrying",
    "transport": "carrying",
    "lower": "carrying",
    "shift": "carrying",
    "align": "carrying",
    "insert": "inserting",
    "back_off": "backing off",
    "release": "releasing",
    "retreat": "releasing",
}
RIM = "on the rim"


def run_episode(env, expert, sc, policy, agent_keys) -> tuple[list[dict], bool]:
    """One expert episode; per step the probe inputs, the labels and the fusion's weights."""
    obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
    expert.reset(env.unwrapped)
    image_sizes, lowdim, history_len = agent_keys
    cfg = policy.config
    history, rows, lifted = [], [], None
    hole = np.asarray(env.unwrapped.target_hole, dtype=float)
    while True:
        history = (history + [obs])[-history_len:]
        phase_before = expert.phase
        action = expert.act(obs, info)
        tip = np.asarray(info["peg_tip"], dtype=float)
        on_rim = (
            phase_before in ("insert", "back_off", "align")
            and info["peg_box_force"] > TOUCH_DETECT
            and tip[2] > BOX_TOP - 0.004
        )
        # just above the rim and free: what a contact detector must tell from the rim frames
        near = (
            phase_before in ("lower", "align", "insert")
            and info["peg_box_force"] < 0.1
            and BOX_TOP < tip[2] < BOX_TOP + 0.012
        )
        if phase_before == "lift" and expert.phase == "transport":
            lifted = {k: obs[k].astype(np.float32) for k in (GEL_LEFT, GEL_RIGHT)}
        batch = stack_observations(
            history,
            image_sizes,
            lowdim,
            n_obs_steps=cfg.n_obs_steps,
            tactile_obs_steps=cfg.tactile_obs_steps,
            obs_stride=cfg.obs_stride,
            crop_ratio=0.95,
        )
        with torch.no_grad():
            # each stream encoded once: the fusion reads the cached features, the probes the last
            for k in (CAMERA, GEL_LEFT, GEL_RIGHT):
                batch[k + FEATURES] = policy.encode_frames(k, batch[k])  # (1, T, frame_dim)
            _, _, weights = policy.encode_observation(batch)
            frame = {k: batch[k + FEATURES][0, -1].numpy() for k in (CAMERA, GEL_LEFT, GEL_RIGHT)}
            dyn = np.concatenate(
                [
                    dynamic_features(batch[k], cfg.dynamic_threshold)[0].flatten().numpy()
                    for k in (GEL_LEFT, GEL_RIGHT)
                ]
            )
            con = None
            if cfg.use_contact:  # F_con of both pads over the T_t frames
                con = torch.cat(policy.contact_features(batch), dim=-1)[0].numpy()
        row = {
            "phase": RIM if on_rim else GROUPS.get(phase_before, phase_before),
            "w_touch": None if weights is None else float(weights[0, 1:].sum()),
            "offset": (hole[:2] - tip[:2]) * 1000.0,  # mm, world frame (the gripper never yaws)
            "force": float(info["peg_box_force"]),
            "near": bool(near),
            "vision": frame[CAMERA],
            "tactile": np.concatenate([frame[GEL_LEFT], frame[GEL_RIGHT]]),
            "dynamic": dyn,
        }
        if con is not None:
            row["contact"] = con
        if lifted is not None:  # the change of each gel image since the peg was lifted, 16 x 16
            diff = [_pool(obs[k].astype(np.float32) - lifted[k]) for k in (GEL_LEFT, GEL_RIGHT)]
            row["gel_change"] = np.concatenate(diff)
        rows.append(row)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return rows, bool(info.get("success"))


def _pool(img: np.ndarray, cells: int = 16) -> np.ndarray:
    """(H, W, 3) -> (cells * cells * 3,) mean over square blocks."""
    h, w, c = img.shape
    return img.reshape(cells, h // cells, cells, w // cells, c).mean(axis=(1, 3)).ravel()


def _cv_predict(x: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int = 5) -> np.ndarray:
    """Out-of-fold ridge predictions, the folds made of whole episodes (`groups`)."""
    order = np.random.default_rng(0).permutation(np.unique(groups))
    pred = np.zeros_like(y)
    for f in range(folds):
        test = np.isin(groups, order[f::folds])
        pred[test] = _ridge_fit_predict(x[~test], y[~test], x[test], groups[~test])
    return pred


def ridge_cv(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> dict:
    """Grouped k-fold ridge (alpha chosen per fold on an inner split): R2 and RMSE per axis."""
    pred = _cv_predict(x, y, groups)
    resid = y - pred
    r2 = 1 - (resid**2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)
    cos = (pred * y).sum(1) / (np.linalg.norm(pred, axis=1) * np.linalg.norm(y, axis=1) + 1e-9)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return {
        "r2": r2.round(3).tolist(),
        "rmse_mm": np.sqrt((resid**2).mean(0)).round(2).tolist(),
        "median_angle_error_deg": float(np.median(angle).round(1)),
    }


def classify_cv(x: np.ndarray, label: np.ndarray, groups: np.ndarray) -> float:
    """Balanced accuracy of a grouped k-fold ridge classifier (targets +-1, threshold 0)."""
    pred = _cv_predict(x, np.where(label, 1.0, -1.0)[:, None], groups)
    hit = (pred[:, 0] > 0) == label
    return float((hit[label].mean() + hit[~label].mean()) / 2)


def _ridge_fit_predict(x, y, x_test, groups, alphas=(1e-2, 1e-1, 1, 10, 100, 1000)):
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xs, xt = (x - mu) / sd, (x_test - mu) / sd
    ym = y.mean(0)
    inner = np.isin(groups, np.unique(groups)[::4])  # a quarter of the training episodes
    best, best_err = alphas[0], np.inf
    for a in alphas:
        w = _solve(xs[~inner], y[~inner] - ym, a)
        err = ((xs[inner] @ w + ym - y[inner]) ** 2).mean()
        if err < best_err:
            best, best_err = a, err
    return xt @ _solve(xs, y - ym, best) + ym


def _solve(x, y, alpha):
    # dual form: the probes have more dimensions than rim frames
    k = x @ x.T
    return x.T @ np.linalg.solve(k + alpha * len(x) * np.eye(len(x)), y)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="an exported gelfusion-variant policy dir")
    ap.add_argument("--episodes", type=int, default=60, help="contact-corrected episodes to run")
    ap.add_argument(
        "--seed", type=int, default=5000, help="training-scenario seed (not the test set)"
    )
    ap.add_argument(
        "--rim-dwell", type=int, default=0, help="steps the expert holds the press on the rim"
    )
    ap.add_argument("--out", default=None, help="write the tables as JSON here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = GelFusionPolicy.from_pretrained(args.policy).eval()
    if policy.fusion is None:
        sys.exit(f"{args.policy}: a policy without a tactile channel; pass a fused variant")
    shapes = policy.expected_shapes()
    image_sizes = {k: tuple(s[-2:]) for k, s in shapes.items() if k in IMAGE_KEYS}
    lowdim = [k for k in shapes if k not in IMAGE_KEYS]
    history_len = max(policy.config.n_obs_steps, policy.config.tactile_obs_steps)
    keys = (image_sizes, lowdim, history_len * policy.config.obs_stride)
    module = task_module("insertion")
    pool = [
        s for s in module.train_scenarios(6 * args.episodes, seed=args.seed) if s.contact_corrected
    ]
    env = make_env("insertion", size="small")
    rows, groups, successes, t0 = [], [], 0, time.time()
    for i, sc in enumerate(pool[: args.episodes]):
        ep_rows, ok = run_episode(
            env, module.Expert(True, seed=i, rim_dwell=args.rim_dwell), sc, policy, keys
        )
        successes += ok
        rows += ep_rows
        groups += [i] * len(ep_rows)
    env.close()
    groups = np.asarray(groups)
    n = min(args.episodes, len(pool))
    print(
        f"{n} contact-corrected expert episodes, {successes} inserted, {len(rows)} steps, "
        f"{time.time() - t0:.0f} s"
    )

    print("\nattention on touch (W_T^l + W_T^r) by phase | steps | median | 90th percentile")
    table = {}
    for name in dict.fromkeys([*GROUPS.values(), RIM]):
        w = np.array([r["w_touch"] for r in rows if r["phase"] == name])
        if len(w):
            table[name] = {
                "steps": len(w),
                "median": float(np.median(w)),
                "p90": float(np.percentile(w, 90)),
            }
            print(f"{name:18s} | {len(w):5d} | {np.median(w):.4f} | {np.percentile(w, 90):.4f}")

    rim = [i for i, r in enumerate(rows) if r["phase"] == RIM and "gel_change" in r]
    y = np.stack([rows[i]["offset"] for i in rim])
    g = groups[rim]
    spread = y.std(0)
    print(
        f"\nprobes of the tip-to-hole offset at {len(rim)} rim frames of {len(np.unique(g))} "
        f"episodes (offset spread x / y {spread[0]:.1f} / {spread[1]:.1f} mm)"
    )
    print("input | dims | R2 x / y | RMSE x / y mm | median direction error")
    probes = {}
    inputs = [k for k in ("gel_change", "tactile", "dynamic", "contact", "vision") if k in rows[-1]]
    for name in inputs:
        x = np.stack([rows[i][name] for i in rim]).astype(np.float64)
        res = ridge_cv(x, y, g)
        probes[name] = {"dims": x.shape[1], **res}
        print(
            f"{name:10s} | {x.shape[1]:4d} | {res['r2'][0]:.2f} / {res['r2'][1]:.2f} | "
            f"{res['rmse_mm'][0]:.1f} / {res['rmse_mm'][1]:.1f} | "
            f"{res['median_angle_error_deg']:.0f} deg"
        )
    free = [i for i, r in enumerate(rows) if r["near"] and "gel_change" in r]
    # as many free frames as rim frames, drawn at random, so the classes weigh alike
    free = sorted(np.random.default_rng(0).choice(free, min(len(rim), len(free)), replace=False))
    both = np.array(rim + free)
    label = np.arange(len(both)) < len(rim)
    print(
        f"\ncontact: {len(rim)} rim frames against {len(free)} free frames less than 12 mm "
        "above the box top, drawn at random (accuracy, chance 0.5)"
    )
    contact = {}
    for name in inputs:
        x = np.stack([rows[i][name] for i in both]).astype(np.float64)
        contact[name] = classify_cv(x, label, groups[both])
        print(f"{name:10s} | {contact[name]:.2f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(
                {
                    "contact_accuracy": contact,
                    "episodes": n,
                    "inserted": successes,
                    "rim_frames": len(rim),
                    "offset_spread_mm": spread.round(2).tolist(),
                    "attention": table,
                    "probes": probes,
                    "policy": args.policy,
                    "seed": args.seed,
                    "rim_dwell": args.rim_dwell,
                },
                f,
                indent=1,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
