"""Scripted-expert demonstrations of a simulated task into an EpisodeStore (`gelfusion collect`).

The demonstrations follow the task's `train_scenarios(n, seed)` (the paper's tables). As in the
paper, only successful demonstrations are kept: a failed one is discarded, counted, and its slot
is retried with a fresh scenario of the same kind (see `scenario_key`), so the stored mix keeps
the table's proportions. Slot i always gets the same scenario sequence, so a rerun of the same
call appends exactly the missing episodes (resumable); each episode is appended atomically (an
interrupted run leaves only whole episodes). `workers > 1` runs slots in a pool of its own
spawned processes and still appends in slot order.

`dart_noise > 0` executes the expert's actions with DART-style noise bursts (`Perturbation`) in
the phases its script moves in free space (`Expert.FREE_SPACE_PHASES`) and records the expert's
clean actions: the demonstrations then show how to come back from the states a policy drifts into.
`rim_dwell` (insertion) has the expert hold the peg pressed on the rim for that many control steps
before it backs off, so the press a policy stalls in is demonstrated with its recovery.
`grasp_miss` (insertion) has its descent land up to that far beside the peg and slide onto it at
the grasp height, so the correction a policy that arrives beside the peg needs is demonstrated.
`grasp_offset` (insertion) has it close up to that far beside the peg's centre, so the carried
peg sits off the TCP, as in a policy's grasps, and the demonstrations bring its tip over the hole.
`dart_over_hole` (insertion) has the bursts act sideways over the hole too, so the tip is shown
brought back over the hole from beside it, whatever the peg's place in the hand.
`hole_miss` (insertion) has the carry end up to that far beside the hole and the lowered tip slide
over it, so the visual correction beside the hole is demonstrated.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import queue
import time
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from gelfusion import schema
from gelfusion.config import DEFAULT_SIZE
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import ConfigError, DatasetError, SimError
from gelfusion.geometry import matrix_to_axis_angle, pose10_to_matrix
from gelfusion.sim import make_env
from gelfusion.sim.env import CAMERA_PX
from gelfusion.sim.perturbation import BURST_RATE, Perturbation
from gelfusion.sim.tasks import task_module
from gelfusion.sim.tasks.insertion.expert import MAX_GRASP_MISS, MAX_GRASP_OFFSET, MAX_HOLE_MISS

MAX_ATTEMPTS = 10  # per slot: a task whose expert fails this often is broken, not unlucky
# Of stores that predate them. `contact_fraction` None: the task's own (the paper's) scenario mix.
RECORD_DEFAULTS = {
    "dart_noise": 0.0,
    "dart_rate": BURST_RATE,
    "contact_fraction": None,
    "rim_dwell": 0,
    "grasp_miss": 0.0,
    "grasp_offset": 0.0,
    "dart_over_hole": False,
    "hole_miss": 0.0,
    "camera_size": None,  # (H, W) the wrist camera rendered at; None: the size's own
}
# What each insertion-only option is and what another task lacks for it (the one-line refusal).
INSERTION_OPTIONS = {
    "rim_dwell": ("steps pressed on the rim", "rim"),
    "grasp_miss": ("the descent beside the peg", "peg"),
    "grasp_offset": ("the close beside the peg's centre", "peg"),
    "dart_over_hole": ("noise bursts while the peg is brought over the hole", "hole"),
    "hole_miss": ("the carry beside the hole", "hole"),
}
log = logging.getLogger(__name__)


def scenario_key(sc) -> tuple:
    """What a replacement must share with a failed scenario: its category, plus the wiping region
    or the insertion's visual / contact-corrected kind where the scenario has one."""
    corrected = getattr(sc, "contact_corrected", None)
    kind = None if corrected is None else ("contact" if corrected else "visual")
    return (sc.category, getattr(sc, "region", None), kind)


def check_contact_fraction(task: str, contact_fraction: float | None) -> float | None:
    """`--contact-fraction` checked for `task` (one-line `ConfigError`s), as a float or None."""
    if contact_fraction is None:
        return None
    if task != "insertion":
        raise ConfigError(
            f"--contact-fraction is an insertion option (the share of contact-corrected "
            f"scenarios); task {task!r} has no contact mix"
        )
    if not (math.isfinite(contact_fraction) and 0 <= contact_fraction <= 1):
        raise ConfigError(f"--contact-fraction={contact_fraction} must be in [0, 1]")
    return float(contact_fraction)


def plan_options(contact_fraction: float | None) -> dict:
    """The keyword arguments of the task's `train_scenarios` that a collection overrides."""
    return {} if contact_fraction is None else {"contact_fraction": contact_fraction}


def slot_scenario(module, planned: list, i: int, attempt: int, seed: int, options=None):
    """The scenario of slot i at a given attempt: the plan's first, then same-kind replacements."""
    if attempt == 0:
        return planned[i]
    key = scenario_key(planned[i])
    rank = sum(scenario_key(s) == key for s in planned[:i])  # distinct replacement per slot
    candidates = module.train_scenarios(len(planned), seed=seed + 7919 * attempt, **(options or {}))
    # a kind absent from this pool (tiny plans): any scenario of the pool
    pool = [s for s in candidates if scenario_key(s) == key] or candidates
    return pool[rank % len(pool)]


def store_scenarios(store: EpisodeStore, task: str | None = None) -> list:
    """The scenario of every episode of a store `collect` wrote, in store order: each episode's
    seed matched to its slot's plan (the planned scenario or a replacement of the same kind); a
    `gelfusion dagger` take-over's from the dagger run's plan (`dagger.takeover_scenario`).
    With `task`, a store of another task is refused in one line."""
    record = store.root.attrs.get("gelfusion_collect")
    if not record:
        raise DatasetError(f"{store.path}: not written by `gelfusion collect` (no scenario plan)")
    if task is not None and record["task"] != task:
        raise DatasetError(f"{store.path}: a store of task {record['task']!r}, expected {task!r}")
    module, seed = task_module(record["task"]), int(record["seed"])
    options = plan_options(record.get("contact_fraction"))
    planned = module.train_scenarios(int(record["episodes"]), seed=seed, **options)
    from gelfusion.dagger import takeover_scenario, takeover_slot  # dagger imports this module

    out = []
    for i in range(store.n_episodes):
        meta = store.episode_meta(i)
        if takeover_slot(meta.get("source", "")) is not None:  # a take-over: the dagger's plan
            out.append(takeover_scenario(store, i))
            continue
        want = int(meta["seed"])
        for attempt in range(MAX_ATTEMPTS):
            scenario = slot_scenario(module, planned, i, attempt, seed, options)
            if scenario.seed == want:
                out.append(scenario)
                break
        else:
            raise DatasetError(
                f"{store.path}: episode {i} (seed {want}) matches no planned scenario"
            )
    return out


def burst_gate(expert) -> tuple[bool, bool]:
    """(active, planar) of the DART bursts in the expert's current phase: on in its
    `FREE_SPACE_PHASES`, and sideways only in its `planar_phases` (insertion's `dart_over_hole`)."""
    planar = expert.phase in getattr(expert, "planar_phases", ())
    return planar or expert.phase in expert.FREE_SPACE_PHASES, planar


def record_episode(env, expert, scenario, perturb: Perturbation | None = None) -> tuple[dict, dict]:
    """Run the expert once; (episode arrays in the store's layout, final info). With `perturb`,
    the env executes the noisy action in the expert's free-space phases, the store keeps the
    expert's."""
    obs, info = env.reset(seed=scenario.seed, options={"scenario": scenario})
    expert.reset(env.unwrapped)
    return finish_episode(env, expert, obs, info, perturb)


def finish_episode(
    env, expert, obs: dict, info: dict, perturb: Perturbation | None = None
) -> tuple[dict, dict]:
    """Run the expert from `obs` / `info` to the episode's end: (arrays in the store's layout,
    final info). `record_episode` starts it at the reset; `gelfusion dagger` where it takes over."""
    frames: dict[str, list] = {k: [] for k in obs}
    actions = []
    while True:
        action = np.asarray(expert.act(obs, info), dtype=np.float32)
        for k, v in obs.items():
            frames[k].append(v)
        actions.append(action)
        executed = action
        if perturb is not None:
            active, planar = burst_gate(expert)
            executed = perturb(action, active=active, planar=planar)
        obs, _, terminated, truncated, info = env.step(executed)
        if terminated or truncated:
            break
    n = len(actions)
    episode = {k: np.stack(v) for k, v in frames.items()}
    episode[schema.ACTION] = np.stack(actions)
    hz = env.unwrapped.config.control_hz
    episode[schema.TIMESTAMP] = np.arange(n, dtype=np.float64) / hz
    # UMI's per-frame copies of the demonstration's first and last commanded pose (pos, rotvec).
    for key, a in ((schema.DEMO_START_POSE, actions[0]), (schema.DEMO_END_POSE, actions[-1])):
        T, _ = pose10_to_matrix(a)
        T = np.asarray(T)
        pose = np.r_[T[:3, 3], np.asarray(matrix_to_axis_angle(T[:3, :3]))].astype(np.float32)
        episode[key] = np.repeat(pose[None], n, axis=0)
    return episode, info


def _worker(
    task: str, sim: dict, seed: int, n: int, dart: tuple, options, expert_kwargs, jobs, results
) -> None:
    """Worker process: build one env (`sim`: make_env's size and camera_size), run slots from
    `jobs` until a None arrives."""
    module = task_module(task)
    planned = module.train_scenarios(n, seed=seed, **options)
    env = make_env(task, **sim)
    try:
        for i in iter(jobs.get, None):
            results.put(run_slot(env, module, planned, i, seed, dart, options, expert_kwargs))
    finally:
        env.close()


def run_slot(
    env,
    module,
    planned: list,
    i: int,
    seed: int,
    dart: tuple = (0.0, BURST_RATE),
    options=None,
    expert_kwargs=None,
):
    """(slot, episode or None, meta, [(scenario key, failure mode) of each discarded attempt]).
    `dart` is (noise std in m, burst rate); its noise is drawn per slot and attempt; `options`
    the plan's `train_scenarios` overrides (`plan_options`), `expert_kwargs` the expert's."""
    failures = []
    noise, rate = dart
    for attempt in range(MAX_ATTEMPTS):
        sc = slot_scenario(module, planned, i, attempt, seed, options)
        expert = module.Expert(
            privileged_contact=True, seed=seed * 1_000_003 + i, **(expert_kwargs or {})
        )
        perturb = None
        if noise > 0:
            perturb = Perturbation(np.random.default_rng([seed, i, attempt]), noise, 0.0, rate)
        episode, info = record_episode(env, expert, sc, perturb)
        if info.get("success"):
            meta = {
                "task": env.unwrapped.task_name,
                "seed": int(sc.seed),
                "success": True,
                "source": "sim-expert",
            }
            return i, episode, meta, failures, scenario_key(sc)
        failures.append((scenario_key(sc), info.get("failure_mode")))
    return i, None, None, failures, scenario_key(planned[i])


def _record(found: dict) -> dict:
    """What must match to resume a store: task, size, seed and the noise (its rate only if any)."""
    r = {
        k: found.get(k, RECORD_DEFAULTS.get(k)) for k in ("task", "size", "seed", *RECORD_DEFAULTS)
    }
    if not r["dart_noise"]:
        r["dart_rate"] = None
    return r


def _open_store(
    out: Path, task: str, size: str, seed: int, episodes: int, dart: tuple, options: dict
):
    """`options`: the plan's and the expert's overrides, as the store records them."""
    record = {"task": task, "size": size, "seed": seed, "dart_noise": dart[0], "dart_rate": dart[1]}
    record.update(options)
    if out.exists():
        # A full store is only read, so several study processes can share one (`ablate`).
        store = EpisodeStore(out)
        if store.n_episodes < episodes:
            store.close()
            store = EpisodeStore(out, mode="a")
        found = store.root.attrs.get("gelfusion_collect")
        if found is not None and _record(found) != _record(record):
            raise DatasetError(
                f"{out}: collected with {_record(found)}, not {_record(record)}; use another --out"
            )
        if found is not None and found.get("episodes") not in (None, episodes):
            log.warning(
                "%s was planned for %s episodes; slots from %s on follow the plan for %s",
                out,
                found["episodes"],
                store.n_episodes,
                episodes,
            )
        return store
    store = EpisodeStore.create(out)
    store.root.attrs["gelfusion_collect"] = {**record, "episodes": episodes}
    return store


def expert_options(
    task: str,
    rim_dwell: int = 0,
    grasp_miss: float = 0.0,
    grasp_offset: float = 0.0,
    dart_over_hole: bool = False,
    hole_miss: float = 0.0,
) -> dict:
    """The scripted expert's keyword arguments for insertion's demonstration options (module
    doc), checked; only those that differ from the default. Another task refuses them."""
    if isinstance(rim_dwell, bool) or not isinstance(rim_dwell, int) or not 0 <= rim_dwell <= 50:
        raise ConfigError(f"--rim-dwell={rim_dwell!r} must be a whole number of steps in [0, 50]")
    for flag, value, limit in (
        ("--grasp-miss", grasp_miss, MAX_GRASP_MISS),
        ("--grasp-offset", grasp_offset, MAX_GRASP_OFFSET),
        ("--hole-miss", hole_miss, MAX_HOLE_MISS),
    ):
        if not (math.isfinite(value) and 0 <= value <= limit):
            raise ConfigError(f"{flag}={value} must be in [0, {limit}] m")
    given = {"rim_dwell": rim_dwell, "grasp_miss": grasp_miss, "grasp_offset": grasp_offset}
    given = {k: v if k == "rim_dwell" else float(v) for k, v in given.items() if v}
    if dart_over_hole:
        given["dart_over_hole"] = True
    if hole_miss:
        given["hole_miss"] = float(hole_miss)
    if given and task != "insertion":
        name = next(iter(given))
        what, lacks = INSERTION_OPTIONS[name]
        raise ConfigError(
            f"--{name.replace('_', '-')} is an insertion option ({what}); task {task!r} has no "
            f"{lacks}"
        )
    return given


def collect(
    task: str,
    out: Path,
    episodes: int,
    seed: int = 0,
    size: str = DEFAULT_SIZE,
    workers: int = 1,
    progress: bool = True,
    dart_noise: float = 0.0,
    dart_rate: float = BURST_RATE,
    contact_fraction: float | None = None,
    rim_dwell: int = 0,
    grasp_miss: float = 0.0,
    grasp_offset: float = 0.0,
    dart_over_hole: bool = False,
    hole_miss: float = 0.0,
    camera_size: tuple[int, int] | None = None,
) -> dict:
    """Fill `out` up to `episodes` successful demonstrations; returns a summary dict.
    `dart_noise` (m) and `dart_rate`: the noise bursts of the executed actions (module doc).
    `contact_fraction` (insertion): the share of contact-corrected scenarios in the plan, in place
    of the paper's third; None keeps the paper's. `rim_dwell` (insertion): control steps the expert
    holds the peg pressed on the rim before it backs off (0: it backs off at once). `grasp_miss`
    (insertion, m): how far beside the peg the expert's descent may land before it slides on.
    `grasp_offset` (insertion, m): how far beside the peg's centre the expert may close (the peg
    then sits off-centre along the pads). `dart_over_hole` (insertion): the bursts also act, sideways,
    while the carried peg is brought down over the hole (`Expert.OVER_HOLE_PHASES`). `hole_miss`
    (insertion, m): how far beside the hole the expert's carry may end before the lowered tip
    slides over it. `camera_size` (H, W): the wrist camera's render size in place of the size's
    (recorded in the store)."""
    if episodes < 1 or workers < 1:
        raise ConfigError(f"--episodes={episodes} and --workers={workers} must be >= 1")
    if not (math.isfinite(dart_noise) and 0 <= dart_noise <= 0.05):
        raise ConfigError(f"--dart-noise={dart_noise} must be in [0, 0.05] m")
    if not (math.isfinite(dart_rate) and 0 < dart_rate <= 1):
        raise ConfigError(f"--dart-rate={dart_rate} must be in (0, 1]")
    contact_fraction = check_contact_fraction(task, contact_fraction)
    expert_kwargs = expert_options(
        task, rim_dwell, grasp_miss, grasp_offset, dart_over_hole, hole_miss
    )
    lo, hi = CAMERA_PX
    if camera_size is not None and not all(lo <= int(v) <= hi for v in camera_size):
        raise ConfigError(
            f"--camera-size={' '.join(map(str, camera_size))} must be H W in [{lo}, {hi}] px"
        )
    if dart_over_hole and not dart_noise:
        raise ConfigError("--dart-over-hole adds phases to the DART bursts; give --dart-noise > 0")
    dart = (float(dart_noise), float(dart_rate))
    options = plan_options(contact_fraction)
    module = task_module(task)
    planned = module.train_scenarios(episodes, seed=seed, **options)
    sim = {"size": size, "camera_size": None if camera_size is None else tuple(camera_size)}
    recorded = {**options, **expert_kwargs}
    if camera_size is not None:
        recorded["camera_size"] = list(sim["camera_size"])
    store = _open_store(Path(out), task, size, seed, episodes, dart, recorded)
    try:  # the store's writer lock is held only while this call appends
        start = store.n_episodes
        todo = list(range(start, episodes))
        stats = {"kept": Counter(), "failed": Counter(), "modes": Counter(), "attempts": 0}
        t0 = time.perf_counter()
        bar = tqdm(
            total=episodes,
            initial=min(start, episodes),
            desc=f"collect {task}",
            unit="ep",
            disable=not progress,
        )

        def consume(result, pending: dict) -> None:
            pending[result[0]] = result
            while store.n_episodes in pending:  # append in slot order, so resuming stays exact
                i, episode, meta, failures, key = pending.pop(store.n_episodes)
                stats["attempts"] += len(failures) + (episode is not None)
                for fkey, mode in failures:
                    stats["failed"][fkey] += 1
                    stats["modes"][mode] += 1
                if episode is None:
                    raise SimError(
                        f"{task}: the expert failed slot {i} {MAX_ATTEMPTS} times ({failures[-1][1]}); the task or expert is broken"
                    )
                store.append_episode(episode, meta)
                stats["kept"][key] += 1
                bar.update(1)
                bar.set_postfix(
                    expert_success=f"{stats['kept'].total() / max(stats['attempts'], 1):.0%}"
                )

        pending: dict = {}
        try:
            if workers == 1 or len(todo) <= 1:
                env = make_env(task, **sim)
                try:
                    for i in todo:
                        result = run_slot(
                            env, module, planned, i, seed, dart, options, expert_kwargs
                        )
                        consume(result, pending)
                finally:
                    env.close()
            else:
                _run_parallel(
                    task,
                    sim,
                    (seed, episodes, dart, options, expert_kwargs),
                    todo,
                    workers,
                    lambda r: consume(r, pending),
                )
        finally:
            bar.close()
        seconds = time.perf_counter() - t0
        # Replacements share their slot's kind, so the store's mix is the plan's first n_episodes.
        stored = Counter(scenario_key(s) for s in planned[: store.n_episodes])
        planned_counts = Counter(scenario_key(s) for s in planned)
        return {
            "store": str(out),
            "episodes": store.n_episodes,
            "new": len(todo),
            "seconds": seconds,
            "planned": planned_counts,
            "stored": stored,
            **stats,
        }
    finally:
        store.close()


def _run_parallel(task, sim: dict, plan: tuple, todo, workers, consume) -> None:
    """`sim`: make_env's size and camera_size; `plan`: (seed, episodes, dart, options,
    expert_kwargs) as `collect` has them."""
    ctx = mp.get_context("spawn")  # fresh interpreters: GL contexts and MuJoCo do not survive fork
    jobs, results = ctx.Queue(), ctx.Queue()
    procs = [
        ctx.Process(target=_worker, args=(task, sim, *plan, jobs, results), daemon=True)
        for _ in range(min(workers, len(todo)))
    ]
    for p in procs:
        p.start()
    for i in todo:
        jobs.put(i)
    for _ in procs:
        jobs.put(None)
    try:
        for _ in todo:
            while True:
                try:
                    result = results.get(timeout=5.0)
                    break
                except queue.Empty:  # check the workers are alive
                    if not any(p.is_alive() for p in procs):
                        raise SimError(
                            f"{task}: every collection worker died (see their errors above)"
                        ) from None
            consume(result)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=5)
