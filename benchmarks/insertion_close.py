"""When a learned insertion policy closes the gripper, against when the demonstrations do.

    python benchmarks/insertion_close.py store STORE
    python benchmarks/insertion_close.py probe --policy RUN/policy --data STORE [--event descend]
    python benchmarks/insertion_close.py trace --policy RUN/policy [--trials 0 1] [--steps 45]
    python benchmarks/insertion_close.py evals RUN/eval_test_n3 [MORE_EVAL_DIRS ...]
    python benchmarks/insertion_close.py servo --policy RUN/policy [--trials 0 4 8]
    python benchmarks/insertion_close.py rim expert RUN/policy [--trials 0 1] [--after 3]

`store`: each demonstration's close (its first action with a width under the gates' `CLOSING`):
the frame, and the TCP height k frames before it (median, 10th and 90th percentile over episodes).
`probe`: on the stored frames leading up to an event of each chosen episode, `--samples` chunks
per frame: the index of the chunk's first action that starts it (99: none in the chunk) against
the demonstrated one. `--event close`: a closing width; `--event descend`: after the lift, a
commanded TCP low enough that a nominally held peg's tip is 5 mm below the box top (the
insertion). `trace`: the expert and then the policy on chosen test trials (`run_trial`, cut at
`--steps`: a cut trial reads as a timeout), one line per control step: TCP height and xy distance
to the peg, the commanded height, xy distance and width, the measured width (`*` marks the first
action of a chunk). `evals`: in each evaluation's trials (`results.json`), where the gripper first
closed (measured width under 40 mm): how many trials closed, the TCP height and its xy distance to
the peg then, the step. `servo`: the open gripper set down and settled at the grasp height 5 or
10 mm beside the peg; how the first chunk's target follows the offset (slope 0: onto the peg,
1: it stays). `rim`: the carried peg's tip offset from the TCP, its distance to the hole's
centre at the first touch, and the commanded height against the TCP's on the steps after it.
`--privileged` (probe,
trace) reads a policy trained by `insertion_privileged.py train`. Figures: investigation.md,
sections 13-14.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from gelfusion.collect import store_scenarios
from gelfusion.data.episodes import EpisodeStore
from gelfusion.data.transforms import stack_observations
from gelfusion.eval.agents import ExpertAgent, PolicyAgent
from gelfusion.eval.rollout import run_trial, select_scenarios
from gelfusion.geometry import matrix_to_rot6d
from gelfusion.models.policy import GelFusionPolicy
from gelfusion.schema import ACTION, EEF_POS, IMAGE_KEYS
from gelfusion.sim.env import DOWN
from gelfusion.sim.tasks import make_env
from gelfusion.sim.tasks.insertion.expert import GRASP_BELOW_TOP, OPEN_WIDTH
from gelfusion.sim.tasks.insertion.gates import CLOSING
from gelfusion.sim.tasks.insertion.scene import BOX_TOP, PEG_HALF_LENGTH

BEFORE = (0, 1, 2, 4, 6, 8)  # frames before the close, as the store table reads them
NONE = 99
# A commanded TCP below this puts a peg held as the expert grasps it with its tip 5 mm below the
# box top: into the hole (the align servo's overshoot and a press on the rim stay above it).
DESCENT_Z = BOX_TOP + 2 * PEG_HALF_LENGTH - GRASP_BELOW_TOP - 0.005
# A measured width under this (mm): the fingers have started to close (open: 45).
MEASURED_CLOSED_MM = 40.0


def close_frame(episode: dict) -> int:
    """The first frame whose demonstrated width closes the gripper."""
    return int(np.argmax(episode[ACTION][:, 9] < CLOSING))


def store_table(path: str) -> None:
    store = EpisodeStore(path)
    frames, heights = [], []
    for i in range(store.n_episodes):
        ep = store.get_episode(i)
        c = close_frame(ep)
        frames.append(c)
        heights.append([ep[EEF_POS][max(c - k, 0), 2] * 1000 for k in BEFORE])
    heights = np.asarray(heights)
    lo, mid, hi = np.percentile(frames, [10, 50, 90])
    print(f"{path}: {store.n_episodes} demonstrations, close at frame {mid:g} ({lo:g}-{hi:g})")
    print("| frames before the close | " + " | ".join(str(k) for k in BEFORE) + " |")
    print("|---" * (len(BEFORE) + 1) + "|")
    cells = [
        f"{np.median(h):.1f} ({np.percentile(h, 10):.1f}-{np.percentile(h, 90):.1f})"
        for h in heights.T
    ]
    print("| TCP z, median (p10-p90), mm | " + " | ".join(cells) + " |")


def first_index(starts: np.ndarray) -> np.ndarray:
    """(N, H) bool -> (N,) the index of the first True per row, NONE if none."""
    return np.where(starts.any(-1), starts.argmax(-1), NONE)


def event_starts(actions: np.ndarray, event: str) -> np.ndarray:
    """(..., 10) actions -> (...) bool: the action starts `event` ('close' or 'descend')."""
    if event == "close":
        return actions[..., 9] < CLOSING
    return (actions[..., 2] < DESCENT_Z) & (actions[..., 9] < CLOSING)  # holding, going down


def event_frame(episode: dict, event: str) -> tuple[int, int]:
    """(the frame at which the demonstration starts `event`, the first frame after the one
    before it: the reset for 'close', the lift above DESCENT_Z for 'descend')."""
    c = close_frame(episode)
    if event == "close":
        return c, 0
    lifted = c + int(np.argmax(episode[ACTION][c:, 2] > DESCENT_Z))
    return lifted + int(np.argmax(event_starts(episode[ACTION][lifted:], event))), lifted + 1


def probe(args) -> None:
    policy = GelFusionPolicy.from_pretrained(args.policy).eval()
    store = EpisodeStore(args.data)
    scenarios = None
    if args.privileged:
        import insertion_privileged as priv

        priv.install()
        scenarios = store_scenarios(store)
    shapes = policy.expected_shapes()
    sizes = {k: tuple(s[-2:]) for k, s in shapes.items() if k in IMAGE_KEYS}
    lowdim = [k for k in shapes if k not in IMAGE_KEYS]
    cfg = policy.config
    for e in args.episodes:
        ep = store.get_episode(e)
        c, first = event_frame(ep, args.event)
        if scenarios is not None:
            policy._privileged = torch.as_tensor(priv.privileged(scenarios[e]))
        print(f"episode {e}: the demonstration starts '{args.event}' at frame {c}")
        print("frame | TCP z mm | demonstrated index | predicted median (p10-p90)")
        for t in range(max(c - 12, first, 1), c + 1):
            history = [{k: ep[k][j] for k in [*sizes, *lowdim]} for j in range(t + 1)]
            one = stack_observations(
                history, sizes, lowdim, cfg.n_obs_steps, cfg.tactile_obs_steps, cfg.obs_stride
            )
            obs = {k: v.expand(args.samples, *v.shape[1:]) for k, v in one.items()}
            chunks = policy.predict_action(obs, seed=0).numpy()  # (samples, H, 10)
            idx = first_index(event_starts(chunks, args.event))
            lo, mid, hi = np.percentile(idx, [10, 50, 90], method="nearest")
            z = ep[EEF_POS][t, 2] * 1000
            print(f"{t:5d} | {z:8.1f} | {c - t:18d} | {mid:g} ({lo:g}-{hi:g})")


class Recording:
    """An agent that keeps every chunk it plans (the rollout executes all of it unless the episode
    ends), so a trace can print the commanded actions beside `run_trial`'s `tcp_path`."""

    def __init__(self, agent):
        self.agent, self.history, self.chunks = agent, getattr(agent, "history", 1), []

    def reset(self) -> None:
        self.agent.reset()
        self.chunks = []

    def plan(self, history, info):
        chunk = np.asarray(self.agent.plan(history, info))
        self.chunks.append(chunk)
        return chunk


def trace(args) -> None:
    if args.privileged:
        import insertion_privileged as priv

        priv.install()
    scenarios = select_scenarios("insertion", "test")
    env = make_env("insertion")
    for who in ("expert", "policy"):
        for k in args.trials:
            sc = scenarios[k]
            peg = np.asarray(sc.peg_xy) * 1000
            if who == "policy":
                agent = PolicyAgent.from_pretrained(args.policy, n_action_steps=args.n_action_steps)
            else:
                agent = ExpertAgent("insertion", env)
            rec = Recording(agent)
            result = run_trial(env, rec, sc.seed, sc, max_steps=args.steps)
            path = np.asarray(result.tcp_path)  # (steps + 1, 4): x, y, z, width in mm
            starts = np.cumsum([0] + [len(c) for c in rec.chunks])
            actions = np.concatenate(rec.chunks)[: result.steps] * 1000
            mode = result.failure_mode or ("success" if result.success else "running")
            print(f"== {who}, test trial {k}: {mode} after {result.steps} steps")
            for t, (tcp, a) in enumerate(zip(path, actions)):
                print(
                    f"{t:3d}{'*' if t in starts else ' '} TCP z {tcp[2]:6.1f} "
                    f"to peg {np.linalg.norm(tcp[:2] - peg):5.1f} | target z {a[2]:6.1f} "
                    f"to peg {np.linalg.norm(a[:2] - peg):5.1f} width {a[9]:5.1f} | width {tcp[3]:5.1f}"
                )
    env.close()


SERVO_OFFSETS_MM = ((0, 0), (5, 0), (-5, 0), (0, 5), (0, -5), (10, 0), (-10, 0), (0, 10), (0, -10))


def servo(args) -> None:
    """Set the open gripper down beside the peg at the grasp height (above the point, then
    straight down, as the expert comes), let it settle, and read where the policy's first chunk
    sends it: `target - peg = slope * (TCP - peg) + bias` per axis. A policy that reads the peg
    from the image has slope 0; one that holds where it is, slope 1."""
    scenarios = select_scenarios("insertion", "test")
    env = make_env("insertion")
    agent = PolicyAgent.from_pretrained(args.policy, n_action_steps=3)
    rot6d = np.asarray(matrix_to_rot6d(DOWN), dtype=np.float32).reshape(6)
    grasp_z = 2 * PEG_HALF_LENGTH - GRASP_BELOW_TOP
    rows, blocked = [], 0
    for k in args.trials:
        sc = scenarios[k]
        peg = np.asarray(sc.peg_xy)
        for off in SERVO_OFFSETS_MM:
            goal = peg + np.asarray(off) / 1000
            obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
            history = [obs]
            waypoints = [*np.linspace([0, 0, 0.3], [*goal, grasp_z + 0.05], 8), [*goal, grasp_z]]
            for t in range(40):
                target = waypoints[min(t, len(waypoints) - 1)]
                action = np.concatenate([target, rot6d, [OPEN_WIDTH]]).astype(np.float32)
                obs, _, _, _, info = env.step(action)
                history.append(obs)
            tcp = np.asarray(obs[EEF_POS][:2])
            if np.linalg.norm(tcp - goal) > 0.001:  # a finger met the peg on the way down
                blocked += 1
                continue
            agent.reset()
            chunk = np.asarray(agent.plan(history, info))[:3]
            rows.append([*(tcp - peg), *(chunk[:, :2].mean(0) - peg)])
    env.close()
    r = np.asarray(rows) * 1000
    print(
        f"{args.policy}: {len(r)} settled placements on test trials {args.trials} ({blocked} blocked)"
    )
    print("| axis | slope | bias, mm | residual, mm |")
    print("|---|---|---|---|")
    for ax, name in ((0, "x"), (1, "y")):
        a = np.c_[r[:, ax], np.ones(len(r))]
        (slope, bias), *_ = np.linalg.lstsq(a, r[:, 2 + ax], rcond=None)
        resid = np.std(r[:, 2 + ax] - a @ [slope, bias])
        print(f"| {name} | {slope:.2f} | {bias:.1f} | {resid:.1f} |")


def rim(args) -> None:
    """Where the carried peg sits in the hand and where it meets the box: per test trial, the
    peg tip's xy offset from the TCP once carried (the hand-eye offset the expert measures and
    corrects for; the policy sees only its tactile and wrist images of it), the tip's xy distance
    to the hole's centre at the first peg-box touch (> TOUCH_DETECT), and whether the next
    `--after` commanded targets lift off (the expert's correction) or press on."""
    scenarios = select_scenarios("insertion", "test")
    env = make_env("insertion")
    print(
        f"| agent | trial | tip from TCP once carried, mm | tip to hole at first touch, mm | "
        f"target - TCP z, next {args.after} steps, mm | outcome |"
    )
    print("|---|---|---|---|---|---|")
    for who in args.agents:
        agent = (
            ExpertAgent("insertion", env)
            if who == "expert"
            else PolicyAgent.from_pretrained(who, n_action_steps=args.n_action_steps)
        )
        for k in args.trials:
            sc = scenarios[k]
            obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
            agent.reset()
            hist = [obs] * max(1, getattr(agent, "history", 1))
            in_hand = touch = None
            after: list[float] = []
            done, steps = False, 0
            while not done and steps < env.unwrapped.max_steps:
                for action in np.asarray(agent.plan(hist, info), dtype=np.float32):
                    tcp = env.unwrapped.tcp_pose()[0]
                    if touch is not None and len(after) < args.after:
                        after.append((action[2] - tcp[2]) * 1000)
                    obs, _, terminated, truncated, info = env.step(action)
                    hist = [*hist[1:], obs]
                    steps += 1
                    tip = np.asarray(info["peg_tip"])
                    tcp = env.unwrapped.tcp_pose()[0]
                    carried = info["progress"]["lifted"] and tip[2] > BOX_TOP + 0.02
                    if carried and in_hand is None:
                        in_hand = (tip[:2] - tcp[:2]) * 1000
                    if touch is None and in_hand is not None and info["peg_box_force"] > 0.8:
                        touch = float(np.linalg.norm(tip[:2] - env.unwrapped.target_hole)) * 1000
                    done = terminated or truncated
                    if done:
                        break
            mode = info.get("failure_mode") or ("success" if info.get("success") else "timeout")
            hand = "-" if in_hand is None else f"{in_hand[0]:+.1f}, {in_hand[1]:+.1f}"
            met = "-" if touch is None else f"{touch:.1f}"
            nxt = " ".join(f"{v:+.1f}" for v in after) or "-"
            name = "expert" if who == "expert" else Path(who).parent.name
            print(f"| {name} | {k} | {hand} | {met} | {nxt} | {mode} |")
    env.close()


def closes_in_trials(eval_dir: str) -> None:
    trials = json.loads((Path(eval_dir) / "results.json").read_text())["per_trial"]
    z, off, steps = [], [], []
    for t in trials:
        path = np.asarray(t["tcp_path"], dtype=float)  # (T, 4): x, y, z, width in mm
        closed = np.flatnonzero(path[1:, 3] < MEASURED_CLOSED_MM) + 1
        if closed.size:
            i = int(closed[0])
            z.append(path[i, 2])
            off.append(np.linalg.norm(path[i, :2] - np.asarray(t["scenario"]["peg_xy"]) * 1000))
            steps.append(i)
    if not z:
        print(f"| {eval_dir} | 0/{len(trials)} | | | |")
        return
    print(
        f"| {eval_dir} | {len(z)}/{len(trials)} | {np.median(z):.0f} ({np.percentile(z, 10):.0f}-"
        f"{np.percentile(z, 90):.0f}) | {np.median(off):.1f} ({np.percentile(off, 90):.0f}) | "
        f"{np.median(steps):.0f} |"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("store", help="the demonstrations' close frame and the TCP height before it")
    s.add_argument("store")
    q = sub.add_parser("probe", help="the predicted close index on a demonstration's frames")
    q.add_argument("--policy", required=True)
    q.add_argument("--data", required=True)
    q.add_argument("--episodes", type=int, nargs="+", default=[0, 1])
    q.add_argument("--samples", type=int, default=32)
    q.add_argument("--event", choices=["close", "descend"], default="close")
    q.add_argument("--privileged", action="store_true")
    r = sub.add_parser("trace", help="per-step expert and policy traces on test trials")
    r.add_argument("--policy", required=True)
    r.add_argument("--trials", type=int, nargs="+", default=[0, 1])
    r.add_argument("--steps", type=int, default=45)
    r.add_argument("--n-action-steps", type=int, default=3)
    r.add_argument("--privileged", action="store_true")
    w = sub.add_parser(
        "servo", help="where the first chunk sends a gripper set down beside the peg"
    )
    w.add_argument("--policy", required=True)
    w.add_argument("--trials", type=int, nargs="+", default=[0, 4, 8, 12, 14, 17])
    m = sub.add_parser("rim", help="the peg in the hand, and where and how it meets the box")
    m.add_argument("agents", nargs="+", help="'expert' or RUN/policy directories")
    m.add_argument("--trials", type=int, nargs="+", default=list(range(12)))
    m.add_argument("--after", type=int, default=3)
    m.add_argument("--n-action-steps", type=int, default=6)
    v = sub.add_parser("evals", help="where the gripper first closed in evaluated trials")
    v.add_argument("dirs", nargs="+")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.cmd == "store":
        store_table(args.store)
    elif args.cmd == "probe":
        probe(args)
    elif args.cmd == "servo":
        servo(args)
    elif args.cmd == "rim":
        rim(args)
    elif args.cmd == "evals":
        print(
            "| eval | closed | TCP z at the close, median (p10-p90), mm | xy to the peg, median (p90), mm | step |"
        )
        print("|---|---|---|---|---|")
        for d in args.dirs:
            closes_in_trials(d)
    else:
        trace(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
