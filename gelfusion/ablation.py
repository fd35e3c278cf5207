"""The paper's ablation study in simulation (Fig. 5-7): one store, every variant trained and
evaluated on the same test scenarios, a table and a bar chart with the failure-mode breakdown.

Resumable at every level: the store is appended to by `collect`, a variant's training resumes
from its `latest` checkpoint, and a variant with a `results.json` is not run again; the report's
wall time adds up every invocation on the work directory. Collection,
training and evaluation are the library's functions, called in this process (collection and
rollouts spread over `workers` processes of their own).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import subprocess
import time
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter, FormatStrFormatter

from gelfusion.collect import RECORD_DEFAULTS, collect
from gelfusion.config import DEFAULT_SIZE, available_presets, load_preset
from gelfusion.errors import ConfigError
from gelfusion.eval import AgentSpec, evaluate, exported_config, wilson_interval
from gelfusion.io import atomic_path, write_json_atomic, write_text_atomic
from gelfusion.machine import describe
from gelfusion.models.encoder_file import encoder_signature
from gelfusion.pretrain import PretrainConfig, noise_recipe, pretrain, schedule
from gelfusion.sim.perturbation import BURST_RATE
from gelfusion.sim.tasks import get_task
from gelfusion.threads import single_threaded_children
from gelfusion.train import train

PAPER_VARIANTS = (
    "gelfusion",
    "vision_only",
    "no_dynamic",
    "concat_fusion",
    "self_attention",
    "long_horizon_3",
)
EXTRA_VARIANTS = {"insertion": ("tactile_resnet34", "tactile_vit")}


def default_variants(task: str) -> tuple[str, ...]:
    """The paper's six (Fig. 5c/6c/7c), plus the tactile backbones for insertion (Fig. 6d)."""
    return PAPER_VARIANTS + EXTRA_VARIANTS.get(task, ())


def git_revision() -> str:
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
        # Dirty means the code differs from the revision; the reports a running study rewrites
        # under results/ do not count.
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ":(top)",
                ":(top,exclude)results",
            ],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


# Each collection option a study can set: its suffix of the store's name and its phrase in the
# report's header (DART's rate is said only beside its noise).
DEMONSTRATION_OPTIONS = {
    "dart_noise": (
        lambda v, o: f"dart{v * 1000:g}mm",
        lambda v, o: f"DART noise bursts of {v:g} m (rate {o.get('dart_rate', BURST_RATE):g})",
    ),
    "dart_rate": (lambda v, o: f"rate{v:g}", None),
    "contact_fraction": (
        lambda v, o: f"contact{v * 100:g}",
        lambda v, o: f"contact-corrected share {v:g}",
    ),
    "rim_dwell": (lambda v, o: f"dwell{v}", lambda v, o: f"rim dwell {v} steps"),
    "grasp_miss": (
        lambda v, o: f"miss{v * 1000:g}mm",
        lambda v, o: f"descent up to {v * 1000:g} mm beside the peg",
    ),
    "grasp_offset": (
        lambda v, o: f"offset{v * 1000:g}mm",
        lambda v, o: f"close up to {v * 1000:g} mm off the peg's centre",
    ),
    "dart_over_hole": (lambda v, o: "overhole", lambda v, o: "bursts over the hole too"),
    "hole_miss": (
        lambda v, o: f"holemiss{v * 1000:g}mm",
        lambda v, o: f"carry up to {v * 1000:g} mm beside the hole",
    ),
}


def _set_options(options: dict) -> dict:
    """The options that differ from collect's defaults (`RECORD_DEFAULTS`), in the table's order;
    a DART rate without DART noise changes nothing and is left out."""
    set_ = {
        k: options[k]
        for k in DEMONSTRATION_OPTIONS
        if options.get(k, RECORD_DEFAULTS[k]) != RECORD_DEFAULTS[k]
    }
    if not set_.get("dart_noise"):
        set_.pop("dart_rate", None)
    return set_


def store_name(task: str, demos: int, options: dict) -> str:
    """The study's store: `<task>_<demos>demos.zarr`, with a suffix per collection option that
    differs from collect's default, so that studies on differently collected data never share
    (or refuse) a store."""
    set_ = _set_options(options)
    suffixes = [DEMONSTRATION_OPTIONS[k][0](v, options) for k, v in set_.items()]
    return "_".join([f"{task}_{demos}demos", *suffixes]) + ".zarr"


def describe_demonstrations(demos: int, options: dict) -> str:
    """The report header's line on the demonstrations and how they were collected."""
    set_ = _set_options(options)
    said = [DEMONSTRATION_OPTIONS[k][1](v, options) for k, v in set_.items() if k != "dart_rate"]
    return f"{demos} ({', '.join(said)})" if said else str(demos)


def eval_dirname(n_action_steps: int) -> str:
    """A run's evaluation folder: `eval` at the agent's default executed horizon, `eval_n<N>`
    otherwise, so one trained policy keeps a result per horizon."""
    return "eval" if n_action_steps == AgentSpec.n_action_steps else f"eval_n{n_action_steps}"


def run_variant(
    task: str,
    variant: str,
    size: str,
    store: Path,
    run_dir: Path,
    overrides: list[str],
    trials: int | None,
    workers: int,
    n_action_steps: int,
    train_trials: int,
    progress: bool,
) -> tuple[dict, dict | None]:
    """Train (resuming if interrupted) and evaluate one variant: (its test results.json, that of
    the over-fit check on `train_trials` of its own training episodes, None without one)."""
    eval_dir = run_dir / eval_dirname(n_action_steps)
    results_path = eval_dir / "results.json"
    timing_path = run_dir / "timing.json"
    timing = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    trained = (run_dir / "policy" / "config.json").is_file() and timing.get("train_done")
    if not results_path.is_file() and not trained:
        cfg = load_preset(variant, size, overrides, task=task)
        cfg.data.store = str(store.resolve())
        resume = (run_dir / "checkpoints" / "latest").exists()
        t0 = time.time()
        train(
            cfg,
            store,
            run_dir,
            resume=resume,
            overwrite=not resume and run_dir.exists(),
            progress=progress,
        )
        timing["train_s"] = timing.get("train_s", 0.0) + time.time() - t0
        timing["train_done"] = True
        timing.update(torch_threads=torch.get_num_threads(), pid=os.getpid())
        write_json_atomic(timing_path, timing)
    policy = AgentSpec(policy=str((run_dir / "policy").resolve()), n_action_steps=n_action_steps)
    if not results_path.is_file():
        t0 = time.time()
        evaluate(
            task, policy, eval_dir, size=size, trials=trials, workers=workers, progress=progress
        )
        timing["eval_s"] = time.time() - t0
        write_json_atomic(timing_path, timing)
    own = None
    own_path = run_dir / f"{eval_dir.name}_own" / "results.json"
    if train_trials and own_path.is_file():
        own = json.loads(own_path.read_text())
    if train_trials and (own is None or own["trials"] != train_trials):
        # the over-fit check: the scenarios of its first training episodes (the store's, the
        # validation split left out)
        data = exported_config(policy.policy).data
        own = evaluate(
            task,
            policy,
            own_path.parent,
            size=size,
            scenarios="train",
            trials=train_trials,
            workers=workers,
            plot=False,
            progress=progress,
            store=data.store,
            split=(data.val_ratio, data.seed),
        )
    return json.loads(results_path.read_text()), own


def summarise(
    task: str,
    variant: str,
    per_seed: list[dict],
    timings: list[dict],
    own: list[dict | None] | None = None,
) -> dict:
    """One row of ablation.json: pooled over seeds, with the per-seed rates; `own`: each seed's
    over-fit check (its own training episodes), pooled the same way where every seed has one."""
    trials = sum(r["trials"] for r in per_seed)
    succ = sum(r["successes"] for r in per_seed)
    modes: dict[str, int] = {}
    for r in per_seed:
        for m, c in r["failure_modes"].items():
            modes[m] = modes.get(m, 0) + c
    phases: dict[str, int] = {}
    for r in per_seed:
        for p, c in r.get("phases_reached", {}).items():
            phases[p] = phases.get(p, 0) + c
    lo, hi = wilson_interval(succ, trials)
    return {
        "variant": variant,
        "task": task,
        "seeds": len(per_seed),
        "trials": trials,
        "successes": succ,
        "success_rate": succ / trials if trials else 0.0,
        "success_rate_ci95": [lo, hi],
        "success_rate_per_seed": [r["success_rate"] for r in per_seed],
        "failure_modes": modes,
        "phases_reached": phases,
        "train_s": sum(t.get("train_s", 0.0) for t in timings),
        "eval_s": sum(t.get("eval_s", 0.0) for t in timings),
        "own_episodes": None
        if not own or any(r is None for r in own)
        else {
            "trials": sum(r["trials"] for r in own),
            "successes": sum(r["successes"] for r in own),
            "success_rate_per_seed": [r["success_rate"] for r in own],
        },
    }


def write_report(out: Path, rows: list[dict], header: dict) -> None:
    """ablation.json, ablation.md and ablation.png (bars in the style of Fig. 5(c)/(d))."""
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "ablation.json", rows)
    modes = sorted({m for r in rows for m in r["failure_modes"]})
    phases = list(dict.fromkeys(p for r in rows for p in r.get("phases_reached", {})))
    lines = [f"# Ablation: {header['task']} ({header['size']} size)", ""]
    lines += [f"- {k}: {v}" for k, v in header.items() if k not in ("task", "size")]
    own = all(r.get("own_episodes") for r in rows)  # the over-fit check's column, where run
    lines += [
        "",
        "| variant | success | 95% CI | "
        + ("own training episodes | " if own else "")
        + " | ".join(modes)
        + " | train min |",
        "|---|---|---|" + "---|" * (len(modes) + own) + "---|",
    ]
    for r in rows:
        lo, hi = r["success_rate_ci95"]
        fit = r.get("own_episodes") or {}
        lines.append(
            f"| {r['variant']} | {r['successes']}/{r['trials']} ({r['success_rate']:.0%}) | "
            f"{lo:.0%}-{hi:.0%} | "
            + (f"{fit['successes']}/{fit['trials']} | " if own else "")
            + " | ".join(str(r["failure_modes"].get(m, 0)) for m in modes)
            + f" | {r['train_s'] / 60:.1f} |"
        )
    if own:
        lines += [
            "",
            "The over-fit check: each policy rolled out on the scenarios of its first training "
            "episodes (the store's, validation episodes left out), beside the test success.",
        ]
    n_seeds = max(len(r["success_rate_per_seed"]) for r in rows)
    if n_seeds > 1:  # one row per training seed, and the spread the chart's error bars show
        lines += [
            "",
            "Success rate per training seed (mean and standard deviation over seeds):",
            "",
            "| variant | " + " | ".join(f"seed {k}" for k in range(n_seeds)) + " | mean | std |",
            "|---|" + "---|" * (n_seeds + 2),
        ]
        for r in rows:
            rates = r["success_rate_per_seed"]
            cells = [f"{x:.0%}" for x in rates] + ["-"] * (n_seeds - len(rates))
            lines.append(
                f"| {r['variant']} | "
                + " | ".join(cells)
                + f" | {np.mean(rates):.0%} | {np.std(rates):.0%} |"
            )
    if phases:  # the funnel: how far each variant gets before it fails
        lines += [
            "",
            "Trials that reached each task phase (furthest phase the judge saw):",
            "",
            "| variant | " + " | ".join(phases) + " |",
            "|---|" + "---|" * len(phases),
        ]
        for r in rows:
            n = r["trials"]
            lines.append(
                f"| {r['variant']} | "
                + " | ".join(f"{r['phases_reached'].get(p, 0)}/{n}" for p in phases)
                + " |"
            )
    write_text_atomic(out / "ablation.md", "\n".join(lines) + "\n")
    plot_ablation(rows, modes, out / "ablation.png", f"{header['task']} ({header['size']})")


def plot_ablation(rows: list[dict], modes: list[str], path: Path, title: str) -> None:
    names = [r["variant"] for r in rows]
    x = np.arange(len(rows))
    fig = Figure(figsize=(1.2 * len(rows) + 2, 4))
    ax = fig.subplots()
    bottom = np.array([r["success_rate"] for r in rows])
    ax.bar(x, bottom, color="#4c9f50", label="success")
    colours = colormaps["Set2"](np.linspace(0, 1, max(1, len(modes)))) if modes else []
    for m, c in zip(modes, colours):
        frac = np.array([r["failure_modes"].get(m, 0) / max(1, r["trials"]) for r in rows])
        ax.bar(x, frac, bottom=bottom, color=c, label=m)
        bottom = bottom + frac
    spread = np.array([np.std(r["success_rate_per_seed"]) for r in rows])
    if any(len(r["success_rate_per_seed"]) > 1 for r in rows):  # seeds: mean +- std over seeds
        means = np.array([np.mean(r["success_rate_per_seed"]) for r in rows])
        ax.errorbar(x, means, yerr=spread, fmt="none", ecolor="black", capsize=4, lw=1)
    for i, r in enumerate(rows):
        ax.text(
            i + 0.12,
            r["success_rate"] + 0.01,
            f"{r['success_rate']:.0%}",
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax.set_xticks(x, names, rotation=25, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("fraction of trials")
    ax.set_title(f"Ablation: {title}")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


ENCODER_RECIPES = ("pretrained", "preset")  # in-domain frozen encoders | the preset as it is


def pretrained_encoders(
    task: str,
    size: str,
    variants: tuple[str, ...],
    work: Path,
    overrides: list[str],
    episodes: int,
    epochs: int,
    workers: int,
    progress: bool,
) -> dict[str, Path]:
    """variant -> its `gelfusion pretrain` file: one pretraining per distinct encoder architecture
    (the six paper variants share one; each tactile backbone gets its own), reused by every
    seed and skipped when the file exists (written atomically, so it is whole). The file is
    named after the architecture and what it was trained on (the task's labels, the episodes,
    epochs and the recipe's noise), so separate invocations on one work directory (one variant
    each, as parallel processes) share it too, and another schedule or label set never reuses a
    stale file."""
    files: dict[str, Path] = {}
    by_architecture: dict[str, Path] = {}
    _, spec = get_task(task).labels()
    noise = noise_recipe(task, size)
    trained_on = {
        "task": task,
        "episodes": episodes,
        "epochs": epochs,
        "labels": [spec.vision_names, spec.tactile_names],
        # a recipe's own noise only, so that files pretrained on the defaults keep their names
        **{k: v for k, v in noise.items() if v != getattr(PretrainConfig, k)},
    }
    for variant in variants:
        policy = load_preset(variant, size, overrides, task=task).policy
        key = json.dumps({**encoder_signature(policy), "trained_on": trained_on}, sort_keys=True)
        if key not in by_architecture:
            digest = hashlib.sha256(key.encode()).hexdigest()[:12]
            path = work / "encoders" / f"{digest}.safetensors"
            if not path.is_file():
                cfg = PretrainConfig(
                    task=task,
                    preset=variant,
                    size=size,
                    overrides=list(overrides),
                    episodes=episodes,
                    epochs=epochs,
                    workers=workers,
                    **noise,
                )
                path.parent.mkdir(parents=True, exist_ok=True)
                pretrain(cfg, path, progress=progress)
            by_architecture[key] = path
        files[variant] = by_architecture[key]
    return files


CURVE_METRICS = (  # (metrics.jsonl key, axis label) of each learning-curve panel
    ("val/action_mm", "open-loop TCP error, first 6 actions (mm)"),
    ("val/gripper_mm", "open-loop width error, first 6 actions (mm)"),
)


def read_curve(run_dir: Path, batch_size: int) -> list[tuple[int, float, float]]:
    """(training samples seen, open-loop position error mm, width error mm) at each validation
    of one run; the width error is NaN where a run's log predates it."""
    path = run_dir / "metrics.jsonl"
    if not path.is_file():
        return []
    points = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill
        if "val/action_mm" in row:
            errors = (float(row.get(key, float("nan"))) for key, _ in CURVE_METRICS)
            points.append((int(row["step"]) * batch_size, *errors))
    return points


def plot_learning_curves(
    curves: dict[str, list[list[tuple[int, float, float]]]], path: Path, title: str
) -> None:
    """Open-loop validation errors (TCP position, gripper width) against training samples, one
    line per variant and seed: whether a row is converged or under-trained."""
    fig = Figure(figsize=(11, 4))
    axes = fig.subplots(1, len(CURVE_METRICS))
    colours = colormaps["tab10"](np.linspace(0, 1, 10))
    for m, (ax, (_, label)) in enumerate(zip(axes, CURVE_METRICS)):
        for i, (variant, runs) in enumerate(curves.items()):
            for k, points in enumerate(runs):
                if points:
                    x = [p[0] for p in points]
                    y = [p[1 + m] for p in points]
                    name = variant if k == 0 else None
                    ax.plot(x, y, color=colours[i % 10], marker=".", lw=1, alpha=0.8, label=name)
        ax.set_xlabel("training samples")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 200k, not 200000 (ticks collide)
        ax.set_ylabel(label)
        ax.set_yscale("log")
        for axis in (ax.yaxis.set_major_formatter, ax.yaxis.set_minor_formatter):
            axis(FormatStrFormatter("%g"))  # 20, not 2 x 10^1
    fig.suptitle(f"Learning curves on the validation episodes: {title}")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


class WallClock:
    """A study's wall time over every invocation on its work directory, so a study resumed or
    extended in several invocations reports its whole time: each invocation's elapsed minutes
    are kept in WORK/wall_time.json (rewritten atomically each time they are recorded)."""

    def __init__(self, work: Path):
        self.path = work / "wall_time.json"
        self.start = time.time()
        started = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(self.start))
        self.key = f"{started}Z pid {os.getpid()} {uuid.uuid4().hex[:6]}"  # one per invocation

    def record(self) -> tuple[float, float, int]:
        """Write this invocation's elapsed time; return (its minutes, the minutes of every
        recorded invocation, how many there are)."""
        ledger = {}
        if self.path.exists():
            try:
                ledger = json.loads(self.path.read_text())
                if not isinstance(ledger, dict) or not all(
                    isinstance(v, (int, float)) for v in ledger.values()
                ):
                    raise ValueError("expected an object of invocation -> minutes")
            except ValueError as e:
                raise ConfigError(f"{self.path}: not a wall-time record ({e})") from None
        ledger[self.key] = round((time.time() - self.start) / 60, 2)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.path, ledger)
        return ledger[self.key], float(sum(ledger.values())), len(ledger)


def ablate(
    task: str,
    size: str = DEFAULT_SIZE,
    variants: tuple[str, ...] | None = None,
    demos: int = 50,
    seeds: int = 1,
    work_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    overrides: list[str] | None = None,
    trials: int | None = None,
    workers: int = 1,
    collect_seed: int = 0,
    progress: bool = True,
    command: str = "",
    encoders: str = "pretrained",
    pretrain_episodes: int | None = None,
    pretrain_epochs: int | None = None,
    jobs: int = 1,
    n_action_steps: int = AgentSpec.n_action_steps,
    demo_options: dict | None = None,
    train_trials: int = 0,
) -> list[dict]:
    """Collect (or reuse) the store, pretrain the encoders once (`encoders="pretrained"`: every
    variant and seed trains its head on the same frozen in-domain encoders; "preset": as the
    preset says), train + evaluate each variant x seed, write the report. Each policy executes
    `n_action_steps` actions of every predicted chunk. `demo_options`: `collect`'s keyword
    arguments for the demonstrations (DART noise, insertion's contact share and rim dwell); the
    store's name says which were given. `train_trials` > 0: each policy is also rolled out on
    that many of its own training episodes' scenarios (the over-fit check), reported beside its
    test success.

    The task's recipe (`gelfusion.config.task_recipe`) is merged under every variant; its
    `pretrain:` section gives the pretraining's episodes and epochs unless they are passed.

    `jobs` > 1 trains and evaluates that many runs at once, each in its own process with one
    torch thread (collection and pretraining stay in this process, on every core): on a small
    CPU one thread per run and one run per core beats one run on every core."""
    get_task(task)
    variants = tuple(variants or default_variants(task))
    unknown = [v for v in variants if v not in available_presets()]
    if unknown:
        raise ConfigError(
            f"unknown variant(s) {', '.join(unknown)}; available: {', '.join(available_presets())}"
        )
    work = Path(work_dir or Path("runs") / "ablate" / f"{task}_{size}")
    out = Path(out_dir or Path("results") / task)
    demo_options = dict(demo_options or {})
    store = work / store_name(task, demos, demo_options)
    clock = WallClock(work)
    revision = git_revision()  # of the code that runs, not of the tree when the report is written
    if jobs < 1:
        raise ConfigError(f"jobs={jobs} must be >= 1")
    if n_action_steps < 1:
        raise ConfigError(f"n_action_steps={n_action_steps} must be >= 1")
    if train_trials < 0:
        raise ConfigError(f"train_trials={train_trials} must be >= 0")
    if encoders not in ENCODER_RECIPES:
        raise ConfigError(f"encoders={encoders!r} must be one of {', '.join(ENCODER_RECIPES)}")
    pretrain_episodes, pretrain_epochs = schedule(task, size, pretrain_episodes, pretrain_epochs)
    collect(
        task,
        store,
        demos,
        seed=collect_seed,
        size=size,
        workers=workers,
        progress=progress,
        **demo_options,
    )
    clock.record()
    files = {}
    if encoders == "pretrained":
        t0 = time.time()
        files = pretrained_encoders(
            task,
            size,
            variants,
            work,
            list(overrides or []),
            pretrain_episodes,
            pretrain_epochs,
            workers,
            progress,
        )
        pretrain_minutes = (time.time() - t0) / 60
        clock.record()
    plan: dict[str, list[tuple[Path, list[str]]]] = {}  # variant -> (run dir, overrides) per seed
    batches: dict[str, int] = {}
    for variant in variants:
        frozen = (
            [f"policy.encoders={files[variant].resolve()}", "policy.freeze_encoders=true"]
            if variant in files
            else []
        )
        variant_overrides = [*frozen, *(overrides or [])]
        batches[variant] = load_preset(variant, size, variant_overrides, task=task).train.batch_size
        plan[variant] = [
            (work / variant / f"seed{k}", [*variant_overrides, f"train.seed={k}"])
            for k in range(seeds)
        ]
    results: dict[tuple[str, int], dict] = {}
    rows: list[dict] = []
    reported: list[str] = []

    def report_finished() -> None:
        """Rows for every variant (in order) whose seeds have all finished: an interrupted
        study still reports what it ran."""
        done = [v for v in variants if all((v, k) in results for k in range(seeds))]
        if done == reported:
            return
        reported[:] = done
        rows.clear()
        curves = {}
        minutes, total, invocations = clock.record()
        for variant in done:
            timings = [json.loads((d / "timing.json").read_text()) for d, _ in plan[variant]]
            per_seed = [results[(variant, k)][0] for k in range(seeds)]
            own = [results[(variant, k)][1] for k in range(seeds)]
            rows.append(summarise(task, variant, per_seed, timings, own))
            curves[variant] = [read_curve(d, batches[variant]) for d, _ in plan[variant]]
        header = {
            "task": task,
            "size": size,
            "command": command or f"gelfusion ablate --task {task} --size {size}",
            "git revision": revision,
            "machine": describe(),
            "demonstrations": describe_demonstrations(demos, demo_options),
            "seeds per variant": seeds,
            "parallel jobs": jobs,
            "actions executed per predicted chunk": n_action_steps,
            "encoders": (
                f"pretrained in-domain and frozen ({pretrain_episodes} pretraining episodes, "
                f"{pretrain_epochs} epochs; {pretrain_minutes:.1f} min in this invocation)"
                if files
                else "as the preset says"
            ),
            "wall time (min)": f"{total:.1f} over {invocations} invocation(s) on this work "
            f"directory ({minutes:.1f} in this one)",
        }
        write_report(out, rows, header)
        plot_learning_curves(curves, out / "learning_curves.png", f"{task} ({size})")

    # (variant, seed) -> run_variant's arguments but the last (progress)
    runs = {
        (v, k): (task, v, size, store, *plan[v][k], trials, workers, n_action_steps, train_trials)
        for v in variants
        for k in range(seeds)
    }
    if jobs == 1:
        for key, args in runs.items():
            results[key] = run_variant(*args, progress)
            report_finished()
    else:
        with (
            single_threaded_children(),
            ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool,
        ):
            # no progress bars in the jobs: one per job would interleave
            futures = {pool.submit(run_variant, *args, False): key for key, args in runs.items()}
            for future in as_completed(futures):
                variant, k = futures[future]
                results[(variant, k)] = future.result()
                if progress:
                    print(f"ablate {task}: {variant} seed {k} done ({len(results)}/{len(runs)})")
                report_finished()
    return rows


__all__ = ["ablate", "default_variants"]
