"""The rollout loop (UMI's deployment loop): keep the last T observations, ask the agent for a
chunk, execute it, re-plan, until the episode ends; and the scenarios an evaluation rolls out."""

from __future__ import annotations

import os
from collections import deque
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Any

import numpy as np

from gelfusion import schema, tactile
from gelfusion.errors import ConfigError
from gelfusion.eval.agents import Agent
from gelfusion.sim.tasks import task_module
from gelfusion.video import VideoWriter, bar_strip, text_strip, tile_panel


@dataclass
class TrialResult:
    seed: int
    scenario: dict
    success: bool
    failure_mode: str | None
    steps: int
    forces: dict[str, dict[str, float]]  # info key -> {"max", "mean"}
    attention: list[float] | None  # mean [W_V, W_T^l, W_T^r] over the episode
    video: str | None = None
    phase: str = ""  # the furthest task phase the judge saw reached (gelfusion.sim.Outcome.phase)
    # TCP position (mm) and gripper width (mm) after reset and after every control step: where
    # the gripper went, e.g. whether a failed grasp ever reached the object.
    tcp_path: list[list[float]] = field(default_factory=list, repr=False)
    trace: dict[str, list] = field(default_factory=dict, repr=False)  # for plots, not saved


def _force_scalars(info: dict) -> dict[str, float]:
    """Scalar entries of `info` that name a force (privileged; only for the report)."""
    out = {}
    for k, v in info.items():
        if (
            "force" in k
            and np.ndim(v) == 0
            and isinstance(v, int | float | np.floating | np.integer)
        ):
            out[k] = float(v)
    return out


def _tcp_mm(obs: dict) -> list[float]:
    """[x, y, z, gripper width] in mm, rounded to 0.1 mm (for results.json)."""
    pos = np.asarray(obs[schema.EEF_POS], dtype=np.float64).reshape(-1)[:3] * 1000.0
    width = float(np.asarray(obs.get(schema.GRIPPER, [np.nan])).reshape(-1)[0]) * 1000.0
    return [round(float(v), 1) for v in (*pos, width)]


def _scenario_dict(scenario: Any) -> dict:
    if scenario is None:
        return {}
    if is_dataclass(scenario):
        d = asdict(scenario)
    else:
        d = dict(scenario)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def run_trial(
    env,
    agent: Agent,
    seed: int,
    scenario=None,
    max_steps: int | None = None,
    video_path: str | os.PathLike | None = None,
) -> TrialResult:
    """One closed-loop episode. The history starts filled with the first frame (as the dataset pads)."""
    options = {"scenario": scenario} if scenario is not None else None
    obs, info = env.reset(seed=seed, options=options)
    agent.reset()
    hist: deque[dict] = deque([obs] * max(1, agent.history), maxlen=max(1, agent.history))
    limit = (
        max_steps
        or getattr(env.unwrapped, "max_steps", None)
        or getattr(env.spec, "max_episode_steps", None)
        or 300
    )
    writer = VideoWriter(video_path) if video_path else None
    forces: dict[str, list[float]] = {}
    attn: list[np.ndarray] = []
    trace: dict[str, list] = {"attention": [], "dynamic": [], "contact": []}
    prev = obs
    tcp_path = [_tcp_mm(obs)] if schema.EEF_POS in obs else []
    steps, done = 0, False
    try:
        while not done and steps < limit:
            chunk = np.asarray(agent.plan(list(hist), info), dtype=np.float32)
            w = getattr(agent, "last_attention", None)
            for action in chunk:
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                hist.append(obs)
                for k, v in _force_scalars(info).items():
                    forces.setdefault(k, []).append(v)
                if w is not None:
                    attn.append(np.asarray(w, dtype=np.float64))
                trace["attention"].append(None if w is None else [float(x) for x in w])
                dyn = [
                    tactile.dynamic_features(np.stack([prev[k], obs[k]]))[0].tolist()
                    for k in schema.TACTILE_KEYS
                    if k in obs
                ]
                trace["dynamic"].append(dyn)
                trace["contact"].append(max(_force_scalars(info).values(), default=0.0))
                if tcp_path:
                    tcp_path.append(_tcp_mm(obs))
                prev = obs
                if writer is not None:
                    imgs = [obs[k] for k in schema.IMAGE_KEYS if k in obs]
                    panel = tile_panel(imgs, labels=["wrist", "gel L", "gel R"])
                    bars = {"W_V": w[0], "W_Tl": w[1], "W_Tr": w[2]} if w is not None else {}
                    lines = [f"step {steps}"] + [
                        f"{k[:14]} {v:.1f}" for k, v in _force_scalars(info).items()
                    ]
                    side = [bar_strip(bars, panel.shape[0])] if bars else []
                    writer.write(
                        np.concatenate([panel, *side, text_strip(lines, panel.shape[0])], axis=1)
                    )
                if terminated or truncated:
                    done = True
                    break
        if writer is not None:
            writer.close()
    except BaseException:
        if writer is not None:
            writer.__exit__(RuntimeError, None, None)
        raise
    success = bool(info.get("success", False))
    mode = info.get("failure_mode")
    if not success and mode is None:
        mode = "timeout"
    return TrialResult(
        seed=int(seed),
        scenario=_scenario_dict(scenario),
        success=success,
        failure_mode=None if success else str(mode),
        steps=steps,
        phase=str(info.get("phase", "")),
        forces={k: {"max": float(np.max(v)), "mean": float(np.mean(v))} for k, v in forces.items()},
        attention=np.mean(attn, axis=0).tolist() if attn else None,
        video=str(video_path) if video_path else None,
        tcp_path=tcp_path,
        trace=trace,
    )


def select_scenarios(
    task: str,
    which: str = "test",
    trials: int | None = None,
    store: str | os.PathLike | None = None,
    split: tuple[float, int] | None = None,
) -> list:
    """The scenarios an evaluation rolls out, truncated (or cycled) to `trials` if given.

    'test': the task's documented test set. 'train' / 'val': the scenarios of a `collect`-written
    store's episodes, the ones a policy was fitted on or held out from, `split` being its
    (val_ratio, seed); without a split every episode is 'train'. 'train' without a store: a
    fresh plan of the training distribution (`train_scenarios(trials or 50)`), episodes no policy
    has seen: the plan depends on its length, so it is no store's first episodes."""
    mod = task_module(task)
    if which == "test":
        scenarios = list(mod.test_scenarios())
    elif which in ("train", "val") and store is not None:
        from gelfusion.collect import store_scenarios
        from gelfusion.data.dataset import split_episodes
        from gelfusion.data.episodes import EpisodeStore

        scenarios = store_scenarios(EpisodeStore(store), task)
        held_out = split_episodes(len(scenarios), *split) if split else None
        if which == "val" and (held_out is None or not held_out.any()):
            raise ConfigError(
                f"--scenarios val: no validation episodes of {store} (it is not the policy's "
                "training store, or its val_ratio is 0)"
            )
        if held_out is not None:
            scenarios = [
                sc for sc, h in zip(scenarios, held_out, strict=True) if h == (which == "val")
            ]
    elif which == "train":
        scenarios = list(mod.train_scenarios(trials or 50))
    elif which == "val":
        raise ConfigError("--scenarios val: needs the store a policy was trained on (--data)")
    else:
        raise ConfigError(f"--scenarios {which!r}: expected 'test', 'train' or 'val'")
    if trials is not None:
        if trials < 1:
            raise ConfigError(f"--trials {trials}: expected >= 1")
        scenarios = [scenarios[i % len(scenarios)] for i in range(trials)]
    return scenarios
