"""Expert-gated rollouts of a trained policy into an EpisodeStore (`gelfusion dagger`, HG-DAgger).

The policy acts on training scenarios as in evaluation. Before each of its actions the task's
gates (`<task>.gates`) look at the episode, and the first that fires hands it to the scripted
expert, which goes on from the state reached (`Expert.take_over`) to the episode's end. The
frames from the take-over on, labelled with the expert's actions, are appended as one episode
(source `dagger:<gate>:<slot>`) when the expert completes the task; the policy's own frames are
never stored, so the store only ever holds expert actions, now also from the states the policy
drifts into. A rollout in which no gate fires, or the policy fails first, adds nothing.

The output store is a new one (with `base`, a copy of a demonstration store, made atomically) or
one this function wrote before: slot i always plays the same scenario with the same policy
noise, so a rerun resumes after the last slot that stored an episode.
"""

from __future__ import annotations

import multiprocessing as mp
import shutil
import time
from collections import Counter, deque
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from gelfusion import schema
from gelfusion.collect import check_contact_fraction, finish_episode, plan_options
from gelfusion.config import DEFAULT_SIZE
from gelfusion.data.episodes import EpisodeStore
from gelfusion.errors import ConfigError, DatasetError
from gelfusion.eval.agents import Agent, AgentSpec
from gelfusion.sim.contract import get_task
from gelfusion.sim.tasks import make_env, task_module

RECORD_KEY = "gelfusion_dagger"
BASE_KEY = "gelfusion_dagger_base"  # episodes copied from --base; this run's own come after them
# [{"first_slot", "slots"}] of every call on the store: slot i played scenario i of
# `train_scenarios(slots)` of the call whose range holds it (a plan depends on its length)
PLANS_KEY = "gelfusion_dagger_plans"
# [{"record", "plans", "first", "end"}] of the dagger runs whose output became this run's base,
# oldest first: their take-overs (episodes first..end-1) read back from their own plans
LINEAGE_KEY = "gelfusion_dagger_lineage"
SOURCE = "dagger"  # episode meta source: "dagger:<gate>:<slot>"


def gated_episode(env, agent: Agent, expert, gates: list, scenario, policy_steps: int):
    """Roll `agent` out on `scenario` until a gate fires, then let `expert` finish.

    Returns (episode arrays or None, outcome): the outcome is the gate's name and the expert's
    result, or why nothing was recorded ("policy success", "policy <failure mode or timeout>")."""
    obs, info = env.reset(seed=scenario.seed, options={"scenario": scenario})
    agent.reset()
    for gate in gates:
        gate.reset()
    history = max(1, agent.history)
    hist: deque[dict] = deque([obs] * history, maxlen=history)  # padded as the dataset pads
    steps = 0
    while steps < policy_steps:
        for action in np.asarray(agent.plan(list(hist), info), dtype=np.float32):
            fired = next((g.name for g in gates if g(env.unwrapped, info, action)), None)
            if fired is not None:
                expert.take_over(env.unwrapped, info)
                episode, info = finish_episode(env, expert, obs, info)
                ok = bool(info.get("success"))
                return (episode if ok else None), (
                    fired,
                    "expert success" if ok else "expert failed",
                )
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            hist.append(obs)
            if terminated or truncated:
                if info.get("success"):
                    return None, (None, "policy success")
                return None, (None, f"policy {info.get('failure_mode') or 'timeout'}")
            if steps >= policy_steps:
                break
    return None, (None, "policy timeout")


def _record(task, size, agent: AgentSpec, seed, gate_names, rim_steps, contact_fraction) -> dict:
    camera = agent.camera_size(size)
    return {
        "task": task,
        "size": size,
        "camera_size": None if camera is None else list(camera),  # None: the size's own
        "agent": asdict(agent),
        "seed": seed,
        "gates": list(gate_names),
        "rim_steps": rim_steps,
        "contact_fraction": contact_fraction,
    }


def _store_task(store: EpisodeStore) -> tuple[str | None, str | None, list | None]:
    """(task, size, wrist camera size) a store was collected for, from its collect record (or
    the dagger record of a store that a dagger run wrote) or its episodes' meta."""
    found = store.root.attrs.get("gelfusion_collect") or store.root.attrs.get(RECORD_KEY) or {}
    task = found.get("task")
    if task is None and store.n_episodes and "task" in store.meta_keys:
        task = store.episode_meta(0)["task"]
    return task, found.get("size"), found.get("camera_size")


def _open_output(out: Path, base: Path | None, record: dict) -> EpisodeStore:
    if out.exists():
        store = EpisodeStore(out, mode="a")
        found = store.root.attrs.get(RECORD_KEY)
        if found is None:
            store.close()
            raise DatasetError(
                f"{out}: not written by gelfusion dagger; give it as --base and a new --out"
            )
        if {k: found.get(k) for k in record} != record:
            store.close()
            raise DatasetError(f"{out}: written with {found}, not {record}; use another --out")
        return store
    if base is None:
        return EpisodeStore.create(out, attrs={RECORD_KEY: record})
    if not base.is_dir():
        raise DatasetError(f"--base {base}: expected an episode store directory")
    with EpisodeStore(base) as src:
        task, size, camera = _store_task(src)
    if task not in (None, record["task"]) or size not in (None, record["size"]):
        raise DatasetError(
            f"--base {base}: collected for task {task!r} at size {size!r}, not "
            f"{record['task']!r} at {record['size']!r}"
        )
    if camera != record["camera_size"]:
        px = lambda c: "the size's own" if c is None else "x".join(map(str, c))  # noqa: E731
        raise DatasetError(
            f"--base {base}: its wrist frames are {px(camera)} px, the take-overs' would be"
            f" {px(record['camera_size'])} px (the policy's camera_shape); collect the base"
            " with --camera-size H W of the policy's"
        )
    tmp = out.with_name(f".{out.name}.partial")
    if tmp.exists():  # a copy that a kill interrupted
        shutil.rmtree(tmp)
    shutil.copytree(base, tmp)
    with EpisodeStore(tmp, mode="a") as copy:  # opening to append trims a tail being written
        attrs = copy.root.attrs
        lineage = list(attrs.get(LINEAGE_KEY, []))
        if RECORD_KEY in attrs:  # the base is another run's output: keep what its plans were
            run = {"record": attrs[RECORD_KEY], "plans": attrs.get(PLANS_KEY, [])}
            lineage.append({**run, "first": int(attrs.get(BASE_KEY, 0)), "end": copy.n_episodes})
        attrs[LINEAGE_KEY] = lineage
        attrs[PLANS_KEY] = []  # this run's own calls
        attrs[RECORD_KEY] = record
        attrs[BASE_KEY] = copy.n_episodes  # a base may hold another run's take-overs
    tmp.rename(out)  # atomic: the output is the whole copy or absent
    return EpisodeStore(out, mode="a")


def takeover_slot(source) -> int | None:
    """The slot of a take-over episode's meta source `dagger:<gate>:<slot>`; None for another's."""
    parts = str(source).split(":")
    return int(parts[2]) if len(parts) == 3 and parts[0] == SOURCE else None


def takeover_gate(source) -> str | None:
    """The gate of a take-over episode's meta source `dagger:<gate>:<slot>`; None for another's."""
    return str(source).split(":")[1] if takeover_slot(source) is not None else None


def takeover_scenario(store: EpisodeStore, i: int):
    """The scenario that take-over episode `i` of a dagger output played: its slot's scenario in
    the plan of the call that played the slot (`PLANS_KEY`, or a base run's in `LINEAGE_KEY`),
    checked against its stored seed."""
    slot = takeover_slot(store.episode_meta(i)["source"])
    attrs = store.root.attrs
    record, plans = attrs.get(RECORD_KEY), attrs.get(PLANS_KEY)
    if i < int(attrs.get(BASE_KEY, 0)):  # a base run's take-over
        run = next((r for r in attrs.get(LINEAGE_KEY, []) if r["first"] <= i < r["end"]), {})
        record, plans = run.get("record"), run.get("plans")
    if record is None or plans is None:
        raise DatasetError(
            f"{store.path}: episode {i} is a take-over whose scenario plan the store does not "
            "keep (an earlier dagger run's, or a store from before plans were recorded)"
        )
    plan = next((p for p in reversed(plans) if p["first_slot"] <= slot < p["slots"]), None)
    if plan is None:
        raise DatasetError(f"{store.path}: episode {i}: slot {slot} is in no recorded plan")
    options = plan_options(record.get("contact_fraction"))
    module = task_module(record["task"])
    scenario = module.train_scenarios(int(plan["slots"]), seed=int(record["seed"]), **options)[slot]
    if int(scenario.seed) != int(store.episode_meta(i)["seed"]):
        raise DatasetError(
            f"{store.path}: episode {i} (seed {store.episode_meta(i)['seed']}) is not slot "
            f"{slot}'s scenario (seed {scenario.seed})"
        )
    return scenario


def _resume_slot(store: EpisodeStore) -> int:
    """The slot after the last one that stored an episode (0 for none). Only the episodes this
    run appended count: a base may itself be the output of another `gelfusion dagger` run."""
    last = -1
    first = int(store.root.attrs.get(BASE_KEY, 0))  # stores of older versions: scan them all
    if "source" in store.meta_keys:
        for source in store.root["meta"]["source"][first : store.n_episodes]:
            slot = takeover_slot(source)
            if slot is not None:
                last = max(last, slot)
    return last + 1


class _Player:
    """Plays slot i (scenario i of the plan, the agent's seeded noise): one env and one agent,
    in this process or in a pool worker."""

    def __init__(self, task, size, agent: AgentSpec, seed, slots, names, gate_options, plan):
        self.seed, self.gate_options = seed, gate_options
        self.gates = {n: get_task(task).gates()[n] for n in names}
        self.module = task_module(task)
        self.planned = self.module.train_scenarios(slots, seed=seed, **plan)
        # The expert needs room to finish after a late take-over; the policy keeps the task's limit.
        self.env = make_env(
            task,
            size=size,
            camera_size=agent.camera_size(size),
            max_episode_steps=2 * self.module.MAX_STEPS,
        )
        self.agent = agent.build(task, self.env)

    def play(self, i: int) -> tuple[int, int, dict | None, tuple]:
        """(slot, scenario seed, the expert's episode or None, outcome of `gated_episode`)."""
        watch = [cls(**self.gate_options.get(n, {})) for n, cls in self.gates.items()]
        expert = self.module.Expert(privileged_contact=True, seed=self.seed * 1_000_003 + i)
        episode, outcome = gated_episode(
            self.env, self.agent, expert, watch, self.planned[i], self.module.MAX_STEPS
        )
        return i, int(self.planned[i].seed), episode, outcome

    def close(self) -> None:
        self.env.close()


_WORKER: dict = {}


def _worker_init(args: tuple) -> None:
    torch.set_num_threads(1)  # the pool's processes share the cores
    _WORKER["player"] = _Player(*args)


def _worker_play(i: int):
    return _WORKER["player"].play(i)


def dagger(
    task: str,
    agent: AgentSpec,
    out: str | Path,
    slots: int,
    base: str | Path | None = None,
    seed: int = 0,
    size: str = DEFAULT_SIZE,
    gates: tuple[str, ...] | None = None,
    rim_steps: int = 2,
    contact_fraction: float | None = None,
    workers: int = 1,
    progress: bool = True,
) -> dict:
    """Play `slots` gated rollouts of `agent` on `train_scenarios(slots, seed)` into `out`
    (module doc); returns a summary dict. `gates`: the task's gate names (None: its default ones);
    `rim_steps`: pressed steps before the rim gate fires; `contact_fraction`: the scenario mix as
    in `gelfusion collect`; `workers` > 1 plays slots in that many spawned processes (one torch
    thread each) and still appends in slot order, so resuming stays exact."""
    available = get_task(task).gates()
    if not available:
        raise ConfigError(
            f"task {task!r} has no take-over gates; gelfusion dagger supports insertion"
        )
    if gates is None:  # a gate may be opt-in (`default = False`)
        names = tuple(n for n, g in available.items() if getattr(g, "default", True))
    else:
        names = tuple(gates)
    unknown = [g for g in names if g not in available]
    if unknown or not names:
        raise ConfigError(
            f"--gates {','.join(names) or '(none)'}: expected some of {', '.join(available)}"
        )
    if slots < 1 or workers < 1:
        raise ConfigError(f"--slots={slots} and --workers={workers} must be >= 1")
    if isinstance(rim_steps, bool) or not isinstance(rim_steps, int) or rim_steps < 1:
        raise ConfigError(f"--rim-steps={rim_steps!r} must be a whole number of steps >= 1")
    contact_fraction = check_contact_fraction(task, contact_fraction)
    record = _record(task, size, agent, seed, names, rim_steps, contact_fraction)
    gate_options = {"rim": {"steps": rim_steps}}
    args = (task, size, agent, seed, slots, names, gate_options, plan_options(contact_fraction))
    out = Path(out)
    store = _open_output(out, None if base is None else Path(base), record)
    try:
        start = _resume_slot(store)
        if start < slots:
            plans = list(store.root.attrs.get(PLANS_KEY, []))
            store.root.attrs[PLANS_KEY] = [*plans, {"first_slot": start, "slots": slots}]
        outcomes: Counter = Counter()
        frames = 0
        t0 = time.perf_counter()
        bar = tqdm(total=slots - start, desc=f"dagger {task}", unit="slot", disable=not progress)

        def consume(i: int, scenario_seed: int, episode: dict | None, outcome: tuple) -> None:
            nonlocal frames
            gate, _ = outcome
            outcomes[outcome] += 1
            if episode is not None:
                meta = {
                    "task": task,
                    "seed": scenario_seed,
                    "success": True,
                    "source": f"{SOURCE}:{gate}:{i}",
                }
                store.append_episode(episode, meta)
                frames += len(episode[schema.ACTION])
            bar.update()

        todo = list(range(start, slots))
        if workers == 1 or len(todo) <= 1:
            player = _Player(*args)
            try:
                for i in todo:
                    consume(*player.play(i))
            finally:
                player.close()
        else:
            ctx = mp.get_context("spawn")  # fresh interpreters: GL contexts do not survive fork
            n = min(workers, len(todo))
            with ProcessPoolExecutor(
                n, mp_context=ctx, initializer=_worker_init, initargs=(args,)
            ) as pool:
                for future in [pool.submit(_worker_play, i) for i in todo]:  # in slot order
                    consume(*future.result())
        bar.close()
        return {
            "store": str(out),
            "episodes": store.n_episodes,
            "slots": len(todo),
            "resumed_at": start,
            "frames": frames,
            "outcomes": outcomes,
            "seconds": time.perf_counter() - t0,
        }
    finally:
        store.close()
