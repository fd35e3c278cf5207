"""Insertion with a perfect wrist encoder: is localisation what the learned policy lacks?

    python benchmarks/insertion_privileged.py train --preset vision_only --task insertion \
        --data STORE --out RUN policy.encoders=ENC policy.freeze_encoders=true
    python benchmarks/insertion_privileged.py eval --policy RUN/policy --task insertion --workers 1
    python benchmarks/insertion_privileged.py copy --policy RUN/policy --data STORE --episode 0

`train` and `eval` run `gelfusion train` / `gelfusion eval` with the frozen wrist features replaced
by the privileged answer to what the camera must find: the peg's and the target hole's world xy (in
decimetres, in the first 4 of the feature's dimensions, the rest 0), constant over an episode. The
training side reads each stored episode's scenario back from its seed (stores written by `gelfusion
collect` for insertion); the evaluation side reads it from the env's info. Everything else (the
GelSight features, proprioception, the head, the recipe) is the tool's. Evaluate with `--workers 1`:
the replacement lives in this process.

`train --answer tcp` / `eval --answer tcp` give the answer as a wrist camera would see it instead:
per frame, the peg's start xy and the hole's xy minus the TCP's (world axes; companded at 5 mm,
then linear in decimetres) and the TCP's height above the box top, in the first 9 dimensions. The
map from it to a relative chunk is the same wherever the peg lies, so every frame of every episode
is a sample of it, where the world answer offers one value per episode.

`train --answer estimate` / `eval --answer estimate` give the same 9 numbers as the wrist encoder
itself estimates them, nothing privileged: the label head kept in the policy's encoder file
(`policy.encoders`, `gelfusion.models.label_head`) reads the peg's tip and the hole in the TCP
frame from the frame's features, and the height is the TCP's (proprioception). The head trained on
the estimates of its own store's frames: a bottleneck between the image and the head, which
measures how much of the gap to `--answer tcp` is the features' information and how much the
head's use of 128 free features. `--answer estimate_near` adds the hole as the near-hole labels
read it (`hole_near_x/y`, regressed only with the peg over or beside the hole): 13 numbers.

`copy` measures how much of a shift of the proprioceptive TCP position passes into the first
predicted action, on chosen frames of a stored episode (64 samples per frame). At these frames the
demonstrated action is the peg's position, which the privileged feature states exactly, so a
policy that reads it should not follow the shift at all; one that copies its own pose does. (With
image features the probe means nothing: the camera moves with the TCP, so a shifted pose with the
same image is a target shifted alike.) With `--answer tcp` the answer is recomputed from the
shifted TCP, as a camera on it would see it: 0 % again means the head reads it.

`copy --touch` shifts, instead of the TCP, the in-hand offset that the contact channel F_con
reads (the pads' centroids moved apart as a peg sitting further along the pads would move them;
the GelSight images stay). Over the hole the demonstrations bring the peg's tip, not the TCP, over
it, so a head that reads the offset from touch moves its TCP target against the shift: -100 %.

`rim --policy RUN/policy --results RUN/eval_test/results.json` rolls the evaluated trials out
again (the same agent, seeds and scenarios; it says where an outcome differs) and prints, per
trial that carried the peg to the hole, where the peg sat in the hand and where its tip and the
TCP were, relative to the hole's centre, when the tip first came down to the rim's height: a
head that reads the in-hand offset puts the tip on the centre, one that ignores it the TCP; then
the insertions by the tip's offset along the pads (the axis F_con reads) and across them.
`rim --answer image` does the same for a head on its own wrist features (nothing replaced).

`dagger --answer tcp --policy RUN/policy ... --workers 1` runs `gelfusion dagger` with such a head
acting before the take-over (e.g. `--gates hole`: the expert places the tip from the head's own
grasps).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from gelfusion.collect import store_scenarios
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import CheckpointError, DatasetError
from gelfusion.eval.agents import PolicyAgent
from gelfusion.geometry import axis_angle_to_matrix
from gelfusion.models.encoder_file import read_label_head
from gelfusion.models.label_head import LabelHead
from gelfusion.models.normalizer import symlog
from gelfusion.models.policy import CONTACT, FEATURES, GelFusionPolicy
from gelfusion.schema import CAMERA, EEF_POS, EEF_ROT, GEL_LEFT, GEL_RIGHT
from gelfusion.sim.tasks.insertion.judge import InsertionProgress
from gelfusion.sim.tasks.insertion.scene import BOX_TOP
from gelfusion.tactile import contact_geometry

DIMS = 4  # peg x, y and hole x, y
SCALE = 10.0  # metres -> decimetres: about the range of the learned features
TCP_DIMS = 9  # the egocentric answer: companded and linear peg, hole offsets; the height
COMPAND = 0.005  # m: the offsets' companding scale (fine near the target)
# world: the scenario's answer; tcp: as the wrist sees it, exactly; estimate: as the wrist
# encoder's own label head reads it from the image (no privileged input), with or without the
# near-hole labels
ANSWERS = ("world", "tcp", "estimate", "estimate_near")
ESTIMATED = {
    "estimate": ("peg_tip_x", "peg_tip_y", "hole_x", "hole_y"),
    "estimate_near": ("peg_tip_x", "peg_tip_y", "hole_x", "hole_y", "hole_near_x", "hole_near_y"),
}
# mm of in-hand offset along the pads per unit of F_con's (u_left - u_right) / 2: the line
# `benchmarks/contact_offset.py` fits on the 500-demonstration offset store (r = -0.999)
MM_PER_UNIT = -12.2


def privileged(scenario) -> np.ndarray:
    """(4,) the peg's and the target hole's world xy, in decimetres."""
    hole = InsertionProgress.start(scenario).target
    return np.array([*scenario.peg_xy, *hole], dtype=np.float32) * SCALE


def egocentric(answer: torch.Tensor, tcp: torch.Tensor) -> torch.Tensor:
    """`answer` (4,) from `privileged`, `tcp` (..., 3) world positions -> (..., 9) the peg's and
    the hole's xy offsets from the TCP (companded at 5 mm, then in dm) and the TCP's height above
    the box top (dm)."""
    offsets = answer.view(2, 2) / SCALE - tcp[..., None, :2]  # (..., 2, 2) metres
    return laid_out(offsets.flatten(-2), tcp)


def laid_out(offsets: torch.Tensor, tcp: torch.Tensor) -> torch.Tensor:
    """The peg's and the hole's xy offsets (..., K) in metres and the TCP positions (..., 3) ->
    (..., 2K + 1): the offsets companded at 5 mm, the offsets in dm, the TCP's height above the
    box top in dm."""
    height = (tcp[..., 2:3] - BOX_TOP) * SCALE
    return torch.cat([symlog(offsets, COMPAND) / COMPAND, offsets * SCALE, height], -1).float()


def write_answer(out: torch.Tensor, world: torch.Tensor, tcp: torch.Tensor | None) -> None:
    """Write the answer into the first dimensions of the features `out` (..., d): the world answer
    (4,) as it is, or, given the TCP positions `tcp` (..., 3), the egocentric one."""
    if tcp is None:
        out[..., :DIMS] = world
    else:
        out[..., :TCP_DIMS] = egocentric(world.double(), tcp.double())


_LABEL_HEADS: dict[str, LabelHead] = {}


def label_head(policy: GelFusionPolicy) -> LabelHead:
    """The label head of the policy's own encoder file (`policy.encoders`), read once."""
    path = policy.config.encoders
    if not path:
        raise SystemExit("error: --answer estimate* needs policy.encoders=<a pretrain file>")
    if path not in _LABEL_HEADS:
        try:
            _LABEL_HEADS[path] = read_label_head(path)
        except CheckpointError as e:
            raise SystemExit(f"error: {e}") from None
    return _LABEL_HEADS[path]


@torch.no_grad()
def estimated(
    head: LabelHead, features: torch.Tensor, tcp: torch.Tensor, names: tuple[str, ...]
) -> torch.Tensor:
    """The egocentric answer as the wrist encoder estimates it: its label head on `features`
    (..., frame_dim) gives the labels `names` (the peg's tip and the hole in the TCP frame);
    companded at 5 mm, then in dm, and the TCP's height above the box top from `tcp` (..., 3),
    the proprioception -> (..., 2 len(names) + 1), `laid_out` as `egocentric`'s."""
    labels = head(features.float())
    try:
        cols = [head.index(n) for n in names]
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    return laid_out(labels[..., cols].double(), tcp.double())  # offsets (..., K) in metres


def install(answer: str = "world") -> None:
    """Replace the wrist features in training (the cached table) and in rollouts."""
    import gelfusion.train as train_module

    cached = train_module.frame_feature_tables
    estimate = answer in ESTIMATED
    names = ESTIMATED.get(answer, ())
    dims = 2 * len(names) + 1

    def tables(policy, dataset, device, *args):
        out = cached(policy, dataset, device, *args)
        store = EpisodeStore(dataset.store_path)
        feats = torch.zeros_like(out[CAMERA + FEATURES])  # (N, frame_dim) or (views, N, d)
        start = 0
        tcp = torch.as_tensor(store.read(EEF_POS)).double()  # (N, 3)
        if estimate:
            feats[..., :dims] = estimated(label_head(policy), out[CAMERA + FEATURES], tcp, names)
            out[CAMERA + FEATURES] = feats
            return out
        for end, sc in zip(store.episode_ends, store_scenarios(store, task="insertion")):
            seen_from = tcp[start:end] if answer == "tcp" else None
            write_answer(feats[..., start:end, :], torch.as_tensor(privileged(sc)), seen_from)
            start = int(end)
        out[CAMERA + FEATURES] = feats
        return out

    train_module.frame_feature_tables = tables
    encode, plan = GelFusionPolicy.encode_frames, PolicyAgent.plan
    tcp_answer = answer == "tcp"

    def encode_frames(self, key, images, obs=None):
        answer = getattr(self, "_privileged", None)
        if key != CAMERA or answer is None or (obs is not None and key + FEATURES in obs):
            return encode(self, key, images, obs)
        if estimate:
            if obs is None or EEF_POS not in obs:
                raise RuntimeError("the estimated answer needs the observed TCP positions")
            feats = encode(self, key, images, obs)  # (B, T, d) the wrist encoder's features
            out = torch.zeros_like(feats)
            out[..., :dims] = estimated(label_head(self), feats, obs[EEF_POS], names)
            return out
        out = torch.zeros(*images.shape[:2], self.frame_encoder(key).frame_dim)  # (B, T, d)
        if tcp_answer and (obs is None or EEF_POS not in obs):
            raise RuntimeError("the egocentric answer needs the observed TCP positions")
        write_answer(out, answer, obs[EEF_POS] if tcp_answer else None)
        return out

    def plan_with_answer(self, history, info):
        # the estimate reads nothing of the scenario: a zero answer only switches the path on
        world = torch.zeros(DIMS) if estimate else torch.as_tensor(privileged(info["scenario"]))
        self.policy._privileged = world
        return plan(self, history, info)

    GelFusionPolicy.encode_frames = encode_frames
    PolicyAgent.plan = plan_with_answer


def observed(agent: PolicyAgent, ep: dict, t: int) -> dict:
    """The head's observation (1, T, ...) at frame `t` of a stored episode, stacked as `gelfusion
    eval` stacks it; the wrist images left out (the probe writes the answer in their place)."""
    keys = (*agent.image_sizes, *agent.lowdim_keys)
    obs = agent.observation([{k: ep[k][i] for k in keys} for i in range(t + 1)])
    del obs[CAMERA]
    return obs


def shift_touch(policy: GelFusionPolicy, obs: dict, mm: float, mm_per_unit: float) -> None:
    """Give the head's contact channel F_con an in-hand offset `mm` further along the pads: its
    pads' centroids moved apart by `mm / mm_per_unit` in (u_left - u_right) / 2. The GelSight
    images (and their learned features) are left as they are."""
    du = mm / mm_per_unit
    for i, (key, sign) in enumerate(((GEL_LEFT, 1.0), (GEL_RIGHT, -1.0))):
        geometry = contact_geometry(
            obs[key].float(), policy.contact_background[i], policy.config.contact_threshold
        )  # (B, T_t, 3): area, u, v
        geometry[..., 1] += sign * du
        obs[key + CONTACT] = geometry


def copy_probe(args) -> None:
    agent = PolicyAgent.from_pretrained(args.policy)
    policy = agent.policy
    if args.touch and not policy.config.use_contact:
        raise SystemExit(
            f"error: --touch: {args.policy} has no contact channel (policy.use_contact)"
        )
    store = EpisodeStore(args.data)
    sc = store_scenarios(store, task="insertion")[args.episode]
    ep = store.get_episode(args.episode)
    n = 64
    moved = "in-hand offset along the pads" if args.touch else "TCP x"
    print(f"episode {args.episode}: first action's xy minus the demonstrated one, mean of {n}")
    print(
        f"frame | TCP-peg mm | TCP-hole mm | {moved} shift mm | action offset x, y mm | passed on"
    )
    hole = np.asarray(InsertionProgress.start(sc).target)
    for t in args.frames:
        one = observed(agent, ep, t)
        base = None
        for shift in args.shifts:
            obs = {k: v.repeat(n, *([1] * (v.dim() - 1))) for k, v in one.items()}
            if args.touch:
                shift_touch(policy, obs, shift, args.mm_per_unit)
            else:
                obs[EEF_POS][..., 0] += shift / 1000
            feats = torch.zeros(n, policy.config.n_obs_steps, policy.vision.frame_dim)
            seen_from = obs[EEF_POS] if args.answer == "tcp" else None  # from the shifted TCP
            write_answer(feats, torch.as_tensor(privileged(sc)), seen_from)
            obs[CAMERA + FEATURES] = feats
            with torch.no_grad():
                cond, reference, _ = policy.encode_observation(obs)
                sample = policy.denoise(cond, torch.Generator().manual_seed(0))
                action = policy._actions_from_model(
                    policy.normalizer.unnormalize("action", sample.float()), reference
                )
            off = (action[:, 0, :2].numpy() - ep["action"][t, :2]).mean(0) * 1000
            base = off if base is None else base
            gap = np.linalg.norm(ep[EEF_POS][t, :2] - np.asarray(sc.peg_xy)) * 1000
            to_hole = np.linalg.norm(ep[EEF_POS][t, :2] - hole) * 1000
            passed = "" if shift == 0 else f"{(off[0] - base[0]) / shift:.0%}"
            print(
                f"{t:5d} | {gap:10.1f} | {to_hole:11.1f} | {shift:10.1f} | "
                f"{off[0]:9.1f}, {off[1]:6.1f} | {passed}"
            )


RIM_HEIGHT = 0.002  # m above the box top: the tip this low over the hole meets the rim or drops in


class _InfoLog(gym.Wrapper):
    """Keeps the info and the TCP's rotation of every step since the last reset (`rim`)."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.infos, self.rotvecs = [info], [obs[EEF_ROT]]
        return obs, info

    def step(self, action):
        out = self.env.step(action)
        self.infos.append(out[-1])
        self.rotvecs.append(out[0][EEF_ROT])
        return out


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two unit vectors, degrees."""
    return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))


def at_the_rim(infos: list[dict], tcp_mm: np.ndarray, rotvecs=None) -> dict | None:
    """mm, world xy: the peg's tip and the TCP relative to the hole's centre at the first step the
    held tip comes within `RIM_HEIGHT` of the box top near the hole, and the tip's offset from the
    TCP there (the in-hand offset); None if it never did. The peg's tilt from the vertical, and
    with the TCP's axis-angle per step (`rotvecs`) how much of it is the gripper's own (its
    approach axis off world down) and how much the peg's in the hand (off the approach axis), and
    the tip's offset along the pads (the TCP's x in the plane: where F_con reads the in-hand offset)
    and across them (the fingers' closing axis)."""
    for i, info in enumerate(infos):
        tip, hole = np.asarray(info["peg_tip"]), np.asarray(info["target_hole"])
        near = np.linalg.norm(tip[:2] - hole) < 0.02
        if info["held"] and near and tip[2] < BOX_TOP + RIM_HEIGHT:
            tcp = tcp_mm[i, :2] / 1000.0
            axis = np.asarray(info["peg_axis"])  # unit, tip to top: +z for an upright peg
            return {
                "tip": (tip[:2] - hole) * 1000,
                "tcp": (tcp - hole) * 1000,
                "in_hand": (tip[:2] - tcp) * 1000,
                "tilt": np.degrees(np.arccos(min(1.0, abs(float(axis[2]))))),
                **({} if rotvecs is None else _tilts(axis, rotvecs[i], (tip[:2] - hole) * 1000)),
            }
    return None


def _tilts(peg_axis: np.ndarray, rotvec, tip_mm: np.ndarray) -> dict:
    """Degrees: the TCP's approach axis (its +z, world down for an upright gripper) off world
    down, and the peg's axis (tip to top) off the approach axis reversed; mm: the tip's xy offset
    `tip_mm` along the pads (the TCP's x, projected on the table) and across them."""
    rot = np.asarray(axis_angle_to_matrix(np.asarray(rotvec, dtype=np.float64)))
    approach, pads = rot[:, 2], rot[:2, 0] / np.linalg.norm(rot[:2, 0])
    return {
        "gripper_tilt": _angle_deg(approach, np.array([0.0, 0.0, -1.0])),
        "in_hand_tilt": _angle_deg(np.asarray(peg_axis, dtype=float), -approach),
        "along": float(tip_mm @ pads),
        "across": float(tip_mm @ np.array([-pads[1], pads[0]])),
    }


RIM_BINS_MM = (0.0, 1.0, 2.0, 3.5, np.inf)


def by_pad_axis(rows: list[tuple[float, float, bool]]) -> list[str]:
    """Table lines: insertions / trials by the tip's |offset| along and across the pads at the rim
    (`rows`: (along mm, across mm, inserted) per trial)."""
    a = np.asarray(rows, dtype=float).reshape(-1, 3)
    lines = [
        "tip off the centre at the rim | along the pads: inserted / trials | across: inserted / trials"
    ]
    for lo, hi in zip(RIM_BINS_MM[:-1], RIM_BINS_MM[1:]):
        cells = []
        for axis in (0, 1):
            m = (np.abs(a[:, axis]) >= lo) & (np.abs(a[:, axis]) < hi)
            cells.append(f"{int(a[m, 2].sum())} / {int(m.sum())}")
        lines.append(f"{lo:g}-{hi:g} mm | {cells[0]} | {cells[1]}")
    return lines


def rim_replay(args) -> None:
    import json

    from gelfusion.eval import AgentSpec, run_trial
    from gelfusion.sim import make_env
    from gelfusion.sim.tasks.insertion.scenarios import Scenario

    saved = json.loads(Path(args.results).read_text())
    agent_kw = saved["agent"] if args.policy is None else {**saved["agent"], "policy": args.policy}
    spec = AgentSpec(**agent_kw)
    env = _InfoLog(make_env("insertion", size=saved["size"]))
    agent = spec.build("insertion", env)
    print(f"{args.policy or spec.kind}: at the rim's height (world xy, mm from the hole's centre)")
    print(
        "trial | outcome | in-hand offset x, y | peg tilt deg: from vertical, gripper's, in the hand"
        " | TCP x, y | tip x, y | tip off centre | tip along, across the pads"
    )
    tips, axes = [], []
    try:
        for i in args.trials or range(len(saved["per_trial"])):
            rec = saved["per_trial"][i]
            sc = Scenario(**rec["scenario"])
            result = run_trial(env, agent, rec["seed"], sc)
            outcome = "success" if result.success else result.failure_mode
            if result.success != rec["success"] or result.failure_mode != rec["failure_mode"]:
                outcome += f" (saved: {rec['failure_mode'] or 'success'})"
            rim = at_the_rim(env.infos, np.asarray(result.tcp_path), env.rotvecs)
            if rim is None:
                print(f"{i:5d} | {outcome} | never at the rim's height")
                continue
            (ox, oy), (cx, cy), (tx, ty) = rim["in_hand"], rim["tcp"], rim["tip"]
            tilts = rim["tilt"], rim["gripper_tilt"], rim["in_hand_tilt"]
            tips.append((np.hypot(tx, ty), np.hypot(cx, cy), result.success, *tilts))
            axes.append((rim["along"], rim["across"], result.success))
            print(
                f"{i:5d} | {outcome} | {ox:6.1f}, {oy:5.1f} | {tilts[0]:4.1f}, {tilts[1]:4.1f}, "
                f"{tilts[2]:4.1f} | {cx:6.1f}, {cy:5.1f} | {tx:6.1f}, {ty:5.1f} | "
                f"{np.hypot(tx, ty):.1f} | {rim['along']:5.1f}, {rim['across']:5.1f}"
            )
    finally:
        env.close()
    if tips:
        t = np.asarray(tips)
        print(
            f"median off the hole's centre at the rim: tip {np.median(t[:, 0]):.1f} mm, TCP "
            f"{np.median(t[:, 1]):.1f} mm ({len(t)} trials; inserted: tip "
            f"{np.median(t[t[:, 2] > 0, 0]) if t[:, 2].any() else float('nan'):.1f} mm)"
        )
        print(
            "median tilt: the peg's from the vertical {:.1f} deg, the gripper's {:.1f}, the peg's in"
            " the hand {:.1f}".format(*np.median(t[:, 3:], axis=0))
        )
        print("\n".join(by_pad_axis(axes)))


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] in ("train", "eval", "dagger"):
        argv, answer = sys.argv[1:], "world"
        if "--answer" in argv:
            i = argv.index("--answer")
            answer = argv[i + 1] if i + 1 < len(argv) else ""
            if answer not in ANSWERS:
                raise SystemExit(f"error: --answer {answer!r}: expected one of {ANSWERS}")
            del argv[i : i + 2]
        install(answer)
        from gelfusion.cli import main as gelfusion

        return gelfusion(argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("copy", help="response of the first action to a shifted TCP position")
    c.add_argument("--policy", required=True)
    c.add_argument("--data", required=True)
    c.add_argument("--episode", type=int, default=0)
    c.add_argument("--frames", type=int, nargs="+", default=[10, 18])
    c.add_argument("--shifts", type=float, nargs="+", default=[0.0, 10.0, 30.0], help="mm")
    c.add_argument(
        "--answer", choices=("world", "tcp"), default="world", help="the head's answer (train)"
    )
    c.add_argument(
        "--touch",
        action="store_true",
        help="shift the in-hand offset that the contact channel F_con reads (mm along the pads, "
        "world x) instead of the TCP",
    )
    c.add_argument(
        "--mm-per-unit",
        type=float,
        default=MM_PER_UNIT,
        help="in-hand offset along the pads per unit of F_con's (u_left - u_right) / 2 "
        "(benchmarks/contact_offset.py on the policy's store; default %(default)s)",
    )
    r = sub.add_parser("rim", help="where the tip and the TCP were as the peg met the rim")
    r.add_argument("--policy", help="the evaluated policy (default: the results' own agent)")
    r.add_argument("--results", required=True, help="the evaluation's results.json")
    r.add_argument("--trials", type=int, nargs="*", help="trial indices (default: all)")
    r.add_argument(
        "--answer",
        choices=(*ANSWERS, "image"),
        default="tcp",
        help="the head's answer (image: a head on its own wrist features, nothing replaced)",
    )
    sub.add_parser("train", help="gelfusion train with the privileged wrist feature [--answer tcp]")
    sub.add_parser("eval", help="gelfusion eval with the privileged wrist feature [--answer tcp]")
    sub.add_parser(
        "dagger", help="gelfusion dagger with the privileged wrist feature (--workers 1)"
    )
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.cmd == "rim":
        if args.answer != "image":
            install(args.answer)
        rim_replay(args)
        return 0
    try:
        copy_probe(args)
    except DatasetError as e:
        raise SystemExit(f"error: {e}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
