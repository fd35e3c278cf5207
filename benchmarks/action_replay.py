"""Are a store's demonstrations reproducible, and does a policy fit them? The over-fit check, taken
apart.

    python benchmarks/action_replay.py --task insertion --data STORE [--policy RUN/policy]

Four measurements on the store's first `--episodes` episodes (scenarios read back from the store):

- `replay`: the recorded actions executed open loop in a fresh env of the episode's scenario, in
  chunks of `--n-action-steps` with no feedback. If this fails, the recording does not describe the
  demonstration (a non-deterministic sim, an action the store lost) and no policy can fit it.
- `round trip` (with `--policy`): closed loop, every chunk is the recorded actions from the step
  reached, passed through the policy's model space at the live pose (relative actions, companding,
  the normaliser and the sampler's clip to [-1, 1]) and back: a lossy action representation shows
  here.
- `open loop` (with `--policy`): at every recorded frame the policy is given the recorded history
  (the rollout's own observation pipeline) and its chunk is compared with the recorded one, per
  phase of the task (the judge's phase during the replay): the position error of the first
  `--n-action-steps` actions, and how much of the demonstrated displacement the chunk's action
  `--n-action-steps` covers (1.0 = the whole move; chunks whose demonstrated move is under 5 mm are
  left out). A memorised policy scores ~1 mm and ~1.0; a closed-loop failure with good open-loop
  numbers is compounding error, not fitting.
- `divergence` (with `--policy`): the policy rolled out on the episode; at each re-plan its chunk
  from the rollout's observation is compared with its chunks (the same noise) from the recorded
  observations at the same state (the TCP within 5 mm and the gripper within 3 mm: a rollout an
  instant ahead of or behind its demonstration has not left it). At the first re-plan where the
  nearest of them differs by more than `--diverge-mm` (mean position error over the chunk), each
  of the policy's inputs (the wrist image, the GelSight images, proprioception) is in turn taken
  from that recording, the rest kept: the input whose swap brings the chunk back is the one that
  sent the rollout off its demonstration. A departure can be harmless (a lift begun a step early);
  the closed-loop outcome (`gelfusion eval --scenarios train`) says which were not.
"""

from __future__ import annotations

import argparse
import sys
from collections import deque

import numpy as np
import torch

from gelfusion import schema
from gelfusion.collect import store_scenarios
from gelfusion.data.episodes import EpisodeStore
from gelfusion.eval.agents import PolicyAgent, exported_config
from gelfusion.eval.rollout import run_trial
from gelfusion.machine import describe
from gelfusion.schema import ACTION
from gelfusion.sim.tasks import make_env

MOVE_MIN_M = 0.005  # chunks whose demonstrated move is shorter are left out of the move ratio
NEAR_MM, NEAR_WIDTH_MM = 5.0, 3.0  # a recorded frame at the rollout's state (divergence)


class ChunkReplay:
    """An agent that plays back an episode's recorded actions from the step it has reached; with a
    policy, each chunk goes through that policy's model space at the live pose and back."""

    history = 1

    def __init__(self, actions: np.ndarray, n: int, horizon: int = 16, policy=None):
        self.actions, self.n, self.horizon, self.policy = actions, n, horizon, policy
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        idx = np.minimum(self.t + np.arange(self.horizon), len(self.actions) - 1)
        chunk = self.actions[idx]  # (H, 10) absolute
        if self.policy is not None:
            chunk = round_trip(self.policy, chunk, history[-1])
        self.t += self.n
        return chunk[: self.n]


@torch.no_grad()
def round_trip(policy, chunk: np.ndarray, obs: dict) -> np.ndarray:
    """(H, 10) absolute actions -> the policy's normalised model space at the pose of `obs`, clipped
    as the sampler clips, -> absolute again."""
    lowdim = {
        k: torch.as_tensor(np.asarray(obs[k], dtype=np.float32))[None, None]
        for k in (schema.EEF_POS, schema.EEF_ROT, schema.GRIPPER)
    }  # (1, 1, d) each
    _, reference = policy._poses(lowdim)
    model = policy._actions_to_model(torch.as_tensor(chunk)[None], reference)
    norm = policy.normalizer.normalize(ACTION, model)
    if policy.config.diffusion.clip_sample:
        norm = norm.clamp(-1.0, 1.0)
    back = policy._actions_from_model(policy.normalizer.unnormalize(ACTION, norm), reference)
    return back[0].numpy()


def episode(store: EpisodeStore, i: int) -> dict[str, np.ndarray]:
    ends = store.episode_ends
    lo, hi = (int(ends[i - 1]) if i else 0), int(ends[i])
    keys = [k for k in store.keys if k in schema.SCHEMA or k == ACTION]
    return {k: store.read(k)[lo:hi] for k in keys}


def replay(env, scenario, actions, n, policy=None) -> tuple[object, list[str]]:
    """(the trial, the judge's phase at each recorded frame)."""
    agent = ChunkReplay(actions, n, policy=policy)
    phases: list[str] = []
    inner = env.unwrapped
    step = inner.step

    def recording_step(action):
        out = step(action)
        phases.append(str(out[-1].get("phase", "")))
        return out

    inner.step = recording_step
    try:
        trial = run_trial(env, agent, int(scenario.seed), scenario, max_steps=len(actions))
    finally:
        del inner.step
    return trial, phases


@torch.no_grad()
def open_loop(agent: PolicyAgent, ep: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, ...]:
    """Per recorded frame: (position error of the first n actions, mm; the move ratio or nan)."""
    T = len(ep[ACTION])
    frames = [{k: v[t] for k, v in ep.items() if k != ACTION} for t in range(T)]
    hist: deque[dict] = deque([frames[0]] * agent.history, maxlen=agent.history)
    agent.reset()
    errors, ratios = np.zeros(T), np.full(T, np.nan)
    for t in range(T):
        if t:
            hist.append(frames[t])
        agent._planned = None
        pred = agent.plan(list(hist), {})  # (n, 10)
        truth = ep[ACTION][np.minimum(t + np.arange(n), T - 1)]
        errors[t] = 1000 * np.linalg.norm(pred[:, :3] - truth[:, :3], axis=1).mean()
        here = ep[schema.EEF_POS][t]
        move = truth[-1, :3] - here
        if np.linalg.norm(move) >= MOVE_MIN_M:
            ratios[t] = float(np.dot(pred[-1, :3] - here, move) / np.dot(move, move))
    return errors, ratios


def input_groups(agent: PolicyAgent) -> dict[str, list[str]]:
    """The policy's inputs by sensor: the observation keys of each."""
    keys = set(agent.image_sizes) | set(agent.lowdim_keys)
    groups = {
        "wrist camera": [schema.CAMERA],
        "GelSight images": list(schema.TACTILE_KEYS),
        "proprioception": list(schema.PROPRIO_KEYS),
    }
    return {name: [k for k in ks if k in keys] for name, ks in groups.items() if keys & set(ks)}


@torch.no_grad()
def chunk_from(agent: PolicyAgent, cond: torch.Tensor, reference, seed: int = 0) -> np.ndarray:
    """(16, 10) absolute actions denoised from a condition (the noise of `seed`)."""
    generator = torch.Generator().manual_seed(seed)
    return agent.policy.actions_from_condition(cond, reference, generator)[0].numpy()


@torch.no_grad()
def condition(agent: PolicyAgent, history: list[dict]):
    """(the policy's global condition, its action reference) for raw per-step observations."""
    cond, reference, _ = agent.policy.encode_observation(agent.observation(history))
    return cond, reference


def matching_frames(ep: dict, obs: dict) -> list[int]:
    """The recorded frames at the rollout's state: the TCP within NEAR_MM and the gripper within
    NEAR_WIDTH_MM of it (a demonstration that waits or moves faster passes one state at several
    steps), else the nearest frame."""
    d = 1000 * np.linalg.norm(ep[schema.EEF_POS] - obs[schema.EEF_POS], axis=1)
    dw = 1000 * np.abs(ep[schema.GRIPPER][:, 0] - np.asarray(obs[schema.GRIPPER]).reshape(-1)[0])
    near = np.flatnonzero((d < NEAR_MM) & (dw < NEAR_WIDTH_MM))
    return near.tolist() if len(near) else [int(np.argmin(d + dw))]


def divergence(env, agent: PolicyAgent, scenario, ep: dict, threshold_mm: float) -> dict | None:
    """Roll the policy out on the episode's scenario; at the first re-plan whose chunk differs by
    more than `threshold_mm` from the chunk of every recorded frame at the same state: the step,
    the matched frame, the gap and the gap left after each input is taken from that frame's
    recorded history. None if the rollout never diverges."""
    T = len(ep[ACTION])
    frames = [{k: v[t] for k, v in ep.items() if k != ACTION} for t in range(T)]
    obs, info = env.reset(seed=int(scenario.seed), options={"scenario": scenario})
    agent.reset()
    hist: deque[dict] = deque([obs] * agent.history, maxlen=agent.history)
    step, h = 0, agent.history

    def gap(a: np.ndarray, b: np.ndarray) -> float:
        return 1000 * float(np.linalg.norm(a[:, :3] - b[:, :3], axis=1).mean())

    while step < T:
        live, reference = condition(agent, list(hist))
        here = chunk_from(agent, live, reference)
        best = None  # (gap, frame, its recorded history, its chunk)
        for t in matching_frames(ep, hist[-1]):
            recorded = [frames[max(0, t - h + 1 + k)] for k in range(h)]
            there = chunk_from(agent, condition(agent, recorded)[0], reference)
            if best is None or gap(here, there) < best[0]:
                best = (gap(here, there), t, recorded, there)
        if best[0] > threshold_mm:
            _, t, recorded, there = best
            out = {"step": step, "frame": t, "phase": str(info.get("phase", "")), "gap": best[0]}
            for name, keys in input_groups(agent).items():
                mixed = [
                    {**o, **{k: r[k] for k in keys}} for o, r in zip(hist, recorded, strict=True)
                ]
                out[name] = gap(chunk_from(agent, condition(agent, mixed)[0], reference), there)
            return out
        for action in here[: agent.n_action_steps]:
            obs, _, terminated, truncated, info = env.step(action)
            hist.append(obs)
            step += 1
            if terminated or truncated:
                return None
    return None


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--data", required=True, help="a store `gelfusion collect` wrote")
    p.add_argument("--policy", help="an exported policy trained on it (round trip, open loop)")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--n-action-steps", type=int, default=6)
    p.add_argument("--diverge-mm", type=float, default=10.0)
    p.add_argument(
        "--no-open-loop",
        dest="open_loop",
        action="store_false",
        help="skip the open-loop table (a re-plan at every recorded frame: the slow part)",
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    store = EpisodeStore(args.data)
    scenarios = store_scenarios(store, args.task)[: args.episodes]
    policy = agent = None
    size = "small"
    if args.policy:
        agent = PolicyAgent.from_pretrained(args.policy, n_action_steps=args.n_action_steps)
        policy, size = agent.policy, exported_config(args.policy).size
    env = make_env(args.task, size=size)
    n = args.n_action_steps
    print(f"# {describe(1)}\n# store {args.data}, n = {n}, policy {args.policy or '-'}\n")
    print("| episode | frames | replay | replay phase | round trip | round-trip phase |")
    print("|---|---|---|---|---|---|")
    by_phase: dict[str, list[tuple[float, float]]] = {}
    diverged: list[tuple[int, dict | None]] = []
    for i, sc in enumerate(scenarios):
        ep = episode(store, i)
        trial, phases = replay(env, sc, ep[ACTION], n)
        row = [str(i), str(len(ep[ACTION])), "yes" if trial.success else "no", trial.phase]
        if policy is not None:
            rt, _ = replay(env, sc, ep[ACTION], n, policy=policy)
            row += ["yes" if rt.success else "no", rt.phase]
            if args.open_loop:
                errors, ratios = open_loop(agent, ep, n)
                frame_phase = [phases[0] if phases else "", *phases][: len(errors)]
                for ph, e, r in zip(frame_phase, errors, ratios, strict=False):
                    by_phase.setdefault(ph, []).append((e, r))
            diverged.append((i, divergence(env, agent, sc, ep, args.diverge_mm)))
        else:
            row += ["-", "-"]
        print("| " + " | ".join(row) + " |")
    if not diverged:
        return
    if by_phase:
        print_open_loop(by_phase, n)
    print_divergence(diverged, list(input_groups(agent)))


def print_open_loop(by_phase: dict, n: int) -> None:
    print(
        f"\n| phase | frames | open-loop error, first {n} (mm, median) | p90 | move ratio at "
        f"action {n} (median) | p10 | chunks |"
    )
    print("|---|---|---|---|---|---|---|")
    for ph, rows in by_phase.items():
        e = np.array([r[0] for r in rows])
        r = np.array([r[1] for r in rows])
        r = r[np.isfinite(r)]
        ratio = (
            f"{np.median(r):.2f} | {np.percentile(r, 10):.2f} | {len(r)}" if len(r) else "- | - | 0"
        )
        print(f"| {ph} | {len(e)} | {np.median(e):.1f} | {np.percentile(e, 90):.1f} | {ratio} |")


def print_divergence(diverged: list, names: list[str]) -> None:
    print(
        "\n| episode | diverged at step | recorded frame | phase | chunk gap (mm) | "
        + " | ".join(f"gap, {n} recorded" for n in names)
        + " |"
    )
    print("|---|---|---|---|---|" + "---|" * len(names))
    for i, d in diverged:
        if d is None:
            print(f"| {i} | never | | | |" + " |" * len(names))
            continue
        cells = " | ".join(f"{d[n]:.1f}" for n in names)
        print(f"| {i} | {d['step']} | {d['frame']} | {d['phase']} | {d['gap']:.1f} | {cells} |")


if __name__ == "__main__":
    sys.exit(main())
