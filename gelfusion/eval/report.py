"""What an evaluation reports: Wilson intervals, the results.json object, the printed table and
the attention / dynamic-feature plot of one episode."""

from __future__ import annotations

import math
import os
from dataclasses import asdict

import numpy as np
from matplotlib.figure import Figure

from gelfusion.eval.rollout import TrialResult
from gelfusion.io import atomic_path
from gelfusion.sim import CONTROL_HZ


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval for a binomial proportion (honest at small n and at 0 or 1)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def phases_reached(phases: tuple[str, ...], reached: list[str]) -> dict[str, int]:
    """How many trials got at least as far as each phase, in the task's order (a funnel: the
    counts never rise). A phase name the task does not list is an error, not a silent zero."""
    order = {name: i for i, name in enumerate(phases)}
    unknown = sorted({r for r in reached if r and r not in order})
    if unknown:
        raise ValueError(f"phases {unknown} are not among the task's phases {list(phases)}")
    furthest = [order[r] if r else -1 for r in reached]
    return {name: sum(f >= i for f in furthest) for i, name in enumerate(phases)}


def aggregate(
    task: str,
    trials: list[TrialResult],
    failure_modes: tuple[str, ...],
    meta: dict | None = None,
    phases: tuple[str, ...] = (),
) -> dict:
    """The results.json object: per-trial records, the aggregate with a Wilson interval and how
    many trials reached each task phase (where the vision-only policy stops, for instance)."""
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
        "phases_reached": phases_reached(phases, [t.phase for t in trials]),
        **(meta or {}),
        "per_trial": [{k2: v for k2, v in asdict(t).items() if k2 != "trace"} for t in trials],
    }


def format_table(results: dict) -> str:
    """A plain-text table of one evaluation (printed by `gelfusion eval`)."""
    lines = [
        f"{'trial':>5}  {'seed':>6}  {'category':<14} {'result':<22} {'steps':>5}  furthest phase"
    ]
    for i, t in enumerate(results["per_trial"]):
        cat = str(t["scenario"].get("category", ""))[:14]
        res = "success" if t["success"] else f"FAIL {t['failure_mode']}"
        lines.append(
            f"{i:>5}  {t['seed']:>6}  {cat:<14} {res:<22} {t['steps']:>5}  {t.get('phase', '')}"
        )
    lo, hi = results["success_rate_ci95"]
    lines.append(
        f"{results['task']}: success {results['successes']}/{results['trials']} = "
        f"{results['success_rate']:.0%} (95% CI {lo:.0%}-{hi:.0%}); failures: "
        + ", ".join(f"{m} {c}" for m, c in results["failure_modes"].items())
    )
    if results.get("phases_reached"):
        n = results["trials"]
        lines.append(
            "phases reached: "
            + ", ".join(f"{p} {c}/{n}" for p, c in results["phases_reached"].items())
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
    t = np.arange(1, len(trial.trace["contact"]) + 1) / CONTROL_HZ  # seconds
    contact = np.asarray(trial.trace["contact"]) > contact_threshold
    events = np.flatnonzero(np.diff(contact.astype(int)) != 0) + 1
    fig = Figure(figsize=(8, 5))  # no pyplot: no GUI backend, no global figure state
    axes = fig.subplots(2, 1, sharex=True)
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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
