"""Closed-loop evaluation in simulation: rollouts, per-trial records, success/failure tables, plots.

The loop is the deployment loop (UMI): keep the last T observations, predict a 16-step chunk,
execute its first `n_action_steps`, re-plan. Anything with `reset()` and
`plan(history, info) -> (n, 10)` can be evaluated: a trained policy (`PolicyAgent`), the scripted
expert (`ExpertAgent`, re-plans every step) or a policy that never moves (`HoldAgent`).
"""

from __future__ import annotations

import json
import math
import os
from collections import deque
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from gelfusion import schema, tactile
from gelfusion.io import write_json_atomic


class Agent(Protocol):
    history: int  # observation frames the agent needs

    def reset(self) -> None: ...

    def plan(self, history: list[dict], info: dict) -> np.ndarray: ...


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
    # TCP position (mm) and gripper width (mm) after reset and after every control step: where
    # the gripper went, e.g. whether a failed grasp ever reached the object.
    tcp_path: list[list[float]] = field(default_factory=list, repr=False)
    trace: dict[str, list] = field(default_factory=dict, repr=False)  # for plots, not saved


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval for a binomial proportion (honest at small n and at 0 or 1)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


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
    from gelfusion.video import VideoWriter, bar_strip, text_strip, tile_panel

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
        forces={k: {"max": float(np.max(v)), "mean": float(np.mean(v))} for k, v in forces.items()},
        attention=np.mean(attn, axis=0).tolist() if attn else None,
        video=str(video_path) if video_path else None,
        tcp_path=tcp_path,
        trace=trace,
    )


def aggregate(
    task: str, trials: list[TrialResult], failure_modes: tuple[str, ...], meta: dict | None = None
) -> dict:
    """The results.json object: per-trial records and the aggregate with a Wilson interval."""
    n = len(trials)
    k = sum(t.success for t in trials)
    counts = {m: 0 for m in failure_modes}
    for t in trials:
        if not t.success:
            counts[t.failure_mode] = counts.get(t.failure_mode, 0) + 1
    lo, hi = wilson_interval(k, n)
    return {
        "task": task,
        "trials": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "success_rate_ci95": [lo, hi],
        "failure_modes": counts,
        **(meta or {}),
        "per_trial": [{k2: v for k2, v in asdict(t).items() if k2 != "trace"} for t in trials],
    }


def format_table(results: dict) -> str:
    """A plain-text table of one evaluation (printed by `gelfusion eval`)."""
    lines = [f"{'trial':>5}  {'seed':>6}  {'category':<14} {'result':<22} {'steps':>5}"]
    for i, t in enumerate(results["per_trial"]):
        cat = str(t["scenario"].get("category", ""))[:14]
        res = "success" if t["success"] else f"FAIL {t['failure_mode']}"
        lines.append(f"{i:>5}  {t['seed']:>6}  {cat:<14} {res:<22} {t['steps']:>5}")
    lo, hi = results["success_rate_ci95"]
    lines.append(
        f"{results['task']}: success {results['successes']}/{results['trials']} = "
        f"{results['success_rate']:.0%} (95% CI {lo:.0%}-{hi:.0%}); failures: "
        + ", ".join(f"{m} {c}" for m, c in results["failure_modes"].items())
    )
    return "\n".join(lines)


CONTACT_N = 0.5  # largest task force above which a step counts as in contact (plots)


def trial_to_plot(results: list[TrialResult], contact_threshold: float = CONTACT_N) -> TrialResult:
    """A whole episode with contact: the first success that touched, else the first trial that
    touched, else the first trial."""
    touched = [r for r in results if max(r.trace["contact"], default=0) > contact_threshold]
    return next((r for r in touched if r.success), (touched or results)[0])


def plot_trial(
    trial: TrialResult, path: str | os.PathLike, contact_threshold: float = CONTACT_N
) -> None:
    """Attention weights W_V, W_T^l, W_T^r over an episode with contact events marked, and the
    dynamic features (mean of the binarized difference, both pads) on the same time axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(1, len(trial.trace["contact"]) + 1) / 10.0  # 10 Hz control
    contact = np.asarray(trial.trace["contact"]) > contact_threshold
    events = np.flatnonzero(np.diff(contact.astype(int)) != 0) + 1
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    att = trial.trace["attention"]
    if any(a is not None for a in att):
        a = np.array([x if x is not None else [np.nan] * 3 for x in att])
        for j, name in enumerate(["$W_V$", "$W_T^l$", "$W_T^r$"]):
            axes[0].plot(t, a[:, j], label=name)
        axes[0].legend(loc="upper right")
    else:
        axes[0].text(
            0.5,
            0.5,
            "no attention weights (policy without cross-attention fusion)",
            ha="center",
            va="center",
            transform=axes[0].transAxes,
        )
    axes[0].set_ylabel("attention weight")
    dyn = (
        np.array([d + [[np.nan, np.nan]] * (2 - len(d)) for d in trial.trace["dynamic"]])
        if trial.trace["dynamic"]
        else np.zeros((0, 2, 2))
    )
    if len(dyn):
        axes[1].plot(t, dyn[:, 0, 0], label="left: mean")
        axes[1].plot(t, dyn[:, 1, 0], label="right: mean")
        axes[1].legend(loc="upper right")
    axes[1].set_ylabel("dynamic feature")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        for e in events:
            ax.axvline(t[e] if e < len(t) else t[-1], color="k", ls=":", lw=0.8)
    status = "success" if trial.success else f"failure: {trial.failure_mode}"
    axes[0].set_title(f"seed {trial.seed} ({status}); dotted: contact on/off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def hold_action(obs: dict) -> np.ndarray:
    """The 10-D action that holds the current pose and gripper width."""
    from gelfusion.geometry import axis_angle_to_rot6d

    rot6d = axis_angle_to_rot6d(np.asarray(obs[schema.EEF_ROT], dtype=np.float64))
    return np.concatenate([obs[schema.EEF_POS], rot6d, np.atleast_1d(obs[schema.GRIPPER])]).astype(
        np.float32
    )


class HoldAgent:
    """A policy that never moves: it commands the first observed pose forever."""

    history = 1

    def __init__(self):
        self._action = None

    def reset(self) -> None:
        self._action = None

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        if self._action is None:
            self._action = hold_action(history[-1])
        return self._action[None]


class ExpertAgent:
    """The task's scripted expert as an agent (privileged state, re-plans every step)."""

    history = 1

    def __init__(self, task: str, env, privileged_contact: bool = True, seed: int = 0):
        from gelfusion.sim.tasks import expert_class

        self.env = env
        self.expert = expert_class(task)(privileged_contact=privileged_contact, seed=seed)

    def reset(self) -> None:
        self.expert.reset(self.env)

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        return np.asarray(self.expert.act(history[-1], info), dtype=np.float32)[None]


class PolicyAgent:
    """A trained policy in the deployment loop: stack the last T observations exactly as the
    dataset does in evaluation mode, predict a 16-step chunk, execute its first `n_action_steps`."""

    def __init__(
        self,
        policy,
        n_action_steps: int = 6,
        seed: int = 0,
        crop_ratio: float = 0.95,
        num_inference_steps: int | None = None,
    ):
        import torch

        self.policy = policy.eval()
        self.n_action_steps = n_action_steps
        self.seed = seed
        self.crop_ratio = crop_ratio
        self.num_inference_steps = num_inference_steps
        shapes = policy.expected_shapes()
        self.image_sizes = {k: tuple(s[-2:]) for k, s in shapes.items() if k in schema.IMAGE_KEYS}
        self.lowdim_keys = [k for k in shapes if k not in schema.IMAGE_KEYS]
        cfg = policy.config
        self.history = max(cfg.n_obs_steps, cfg.tactile_obs_steps) * cfg.obs_stride
        if not 1 <= n_action_steps <= cfg.action_horizon:
            from gelfusion.errors import ConfigError

            raise ConfigError(
                f"n_action_steps={n_action_steps} must be in [1, {cfg.action_horizon}]"
            )
        self._generator = torch.Generator().manual_seed(seed)
        self.last_attention = None

    @classmethod
    def from_pretrained(cls, path, **kwargs) -> PolicyAgent:
        from gelfusion.models.policy import GelFusionPolicy

        policy = GelFusionPolicy.from_pretrained(path)
        data = json.loads((Path(path) / "config.json").read_text()).get("data", {})
        kwargs.setdefault("crop_ratio", data.get("crop_ratio", 0.95))
        return cls(policy, **kwargs)

    def reset(self) -> None:
        import torch

        self.policy.reset()
        self._generator = torch.Generator().manual_seed(self.seed)
        self.last_attention = None

    def plan(self, history: list[dict], info: dict) -> np.ndarray:
        from gelfusion.data.transforms import stack_observations

        cfg = self.policy.config
        obs = stack_observations(
            history,
            self.image_sizes,
            self.lowdim_keys,
            n_obs_steps=cfg.n_obs_steps,
            tactile_obs_steps=cfg.tactile_obs_steps,
            obs_stride=cfg.obs_stride,
            crop_ratio=self.crop_ratio,
        )
        actions = self.policy.predict_action(
            obs, generator=self._generator, num_inference_steps=self.num_inference_steps
        )
        w = self.policy.last_attention_weights
        self.last_attention = None if w is None else w[0].float().cpu().numpy()
        return actions[0, : self.n_action_steps].float().cpu().numpy()


# ---------------------------------------------------------------------- orchestration

AGENT_KINDS = ("policy", "expert", "expert_vision", "hold")


def make_env(task: str, size: str = "small"):
    """The task's gymnasium env at a preset size (without gymnasium's checker wrappers)."""
    import gymnasium as gym

    from gelfusion.sim.tasks import get_task

    return gym.make(get_task(task).env_id, size=size, disable_env_checker=True)


def make_agent(spec: dict, task: str, env):
    """Build an agent from a picklable spec ({"kind": ..., "policy": path, ...})."""
    kind = spec["kind"]
    if kind == "policy":
        return PolicyAgent.from_pretrained(
            spec["policy"],
            n_action_steps=spec.get("n_action_steps", 6),
            seed=spec.get("seed", 0),
            num_inference_steps=spec.get("num_inference_steps"),
        )
    if kind in ("expert", "expert_vision"):
        return ExpertAgent(
            task, env.unwrapped, privileged_contact=kind == "expert", seed=spec.get("seed", 0)
        )
    if kind == "hold":
        return HoldAgent()
    from gelfusion.errors import ConfigError

    raise ConfigError(f"agent kind {kind!r} unknown; expected one of {', '.join(AGENT_KINDS)}")


_WORKER: dict = {}


def _worker_init(task: str, size: str, spec: dict) -> None:
    import torch

    torch.set_num_threads(1)
    env = make_env(task, size)
    _WORKER.update(env=env, agent=make_agent(spec, task, env))


def _worker_trial(args) -> TrialResult:
    seed, scenario, video_path = args
    return run_trial(_WORKER["env"], _WORKER["agent"], seed, scenario, video_path=video_path)


def select_scenarios(task: str, which: str = "test", trials: int | None = None) -> list:
    """The task's documented test set (or train scenarios), truncated to `trials` if given."""
    from gelfusion.errors import ConfigError
    from gelfusion.sim.tasks import task_module

    mod = task_module(task)
    if which == "test":
        scenarios = list(mod.test_scenarios())
    elif which == "train":
        scenarios = list(mod.train_scenarios(trials or 50))
    else:
        raise ConfigError(f"--scenarios {which!r}: expected 'test' or 'train'")
    if trials is not None:
        if trials < 1:
            raise ConfigError(f"--trials {trials}: expected >= 1")
        scenarios = [scenarios[i % len(scenarios)] for i in range(trials)]
    return scenarios


def evaluate(
    task: str,
    spec: dict,
    out_dir: str | os.PathLike,
    size: str = "small",
    scenarios: str = "test",
    trials: int | None = None,
    video_dir=None,
    workers: int = 1,
    plot: bool = True,
    progress: bool = True,
) -> dict:
    """Roll `spec`'s agent out on the task's scenarios; write results.json (+ plot, videos)."""
    from tqdm import tqdm

    from gelfusion.sim.tasks import task_module

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scen = select_scenarios(task, scenarios, trials)
    jobs = []
    for i, sc in enumerate(scen):
        video = Path(video_dir) / f"trial_{i:02d}_seed{sc.seed}.mp4" if video_dir else None
        jobs.append((int(sc.seed), sc, video))
    bar = tqdm(total=len(jobs), desc=f"eval {task}", disable=not progress, unit="trial")
    results: list[TrialResult] = []
    if workers <= 1:
        _worker_init(task, size, spec)
        for job in jobs:
            results.append(_worker_trial(job))
            bar.update()
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_worker_init, initargs=(task, size, spec)
        ) as pool:
            for r in pool.map(_worker_trial, jobs):
                results.append(r)
                bar.update()
    bar.close()
    meta = {"agent": {k: str(v) for k, v in spec.items()}, "size": size, "scenarios": scenarios}
    summary = aggregate(task, results, tuple(task_module(task).FAILURE_MODES), meta)
    write_json_atomic(out_dir / "results.json", summary)
    if plot and results:
        plot_trial(trial_to_plot(results), out_dir / "attention.png")
    return summary
