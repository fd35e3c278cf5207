"""CPU thread policy: how many torch threads to run, and how OpenMP's idle threads wait.

torch's OpenMP threads spin-wait between parallel regions. With more threads than free cores,
a spinning thread holds a core that another thread needs, and every region waits for the slowest:
a 2-thread training step beside one busy process ran up to 14x slower than alone. Two rules fix it:

- `configure_cpu` (called by the `gelfusion` command before torch loads) makes idle OpenMP threads
  sleep (`OMP_WAIT_POLICY=PASSIVE`) and runs one thread per usable core; a user's explicit
  `OMP_NUM_THREADS` / `OMP_WAIT_POLICY` always wins. The thread count stays fixed, so a run repeats
  bit for bit (a different count changes the floating-point summation order).
- `train.cpu_threads` narrows the count for a training run's optimizer steps, and for the trained
  policy's rollouts in `gelfusion eval` (`policy_threads`), when the command chose it
  (`apply_train_threads`): small networks are overhead-bound, and sleeping threads wake late.
- `ThreadGovernor` (called once per training step, opt-in with `GELFUSION_ADAPTIVE_THREADS=1`)
  watches how much CPU *other* processes take (from /proc/stat minus this process's own time) and
  lowers torch's thread count to the cores left free, raising it again when they free up: faster
  on a shared machine, at the price of that exact repeatability.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

# A core counts as taken when other processes use at least this fraction of it on average.
BUSY_CORE_FRACTION = 0.5

# Set by `configure_cpu` when the thread count is the command's, not the user's (children inherit it).
CHOSEN_ENV = "GELFUSION_THREADS_CHOSEN"


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, which containers and taskset narrow)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class CpuPolicy:
    threads: int
    wait_policy: str
    chosen: bool  # True when the thread count is ours (the user fixed none)


def configure_cpu(environ: dict | None = None) -> CpuPolicy:
    """Set OpenMP's environment before torch is imported; return what was chosen.

    Must run before the first `import torch` in the process (OpenMP reads its environment once).
    """
    env = os.environ if environ is None else environ
    user_threads = env.get("OMP_NUM_THREADS")
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if user_threads:
        try:
            threads = max(1, int(user_threads))
        except ValueError:
            threads = usable_cores()
        # a child of a process that chose (a DataLoader worker, an ablation job): still the command's
        return CpuPolicy(threads, env["OMP_WAIT_POLICY"], chosen=env.get(CHOSEN_ENV) == "1")
    threads = usable_cores()
    env["OMP_NUM_THREADS"] = str(threads)  # children (workers, torchrun ranks) inherit it
    env[CHOSEN_ENV] = "1"
    return CpuPolicy(threads, env["OMP_WAIT_POLICY"], chosen=True)


def apply_train_threads(requested: int | None) -> int:
    """Run torch at `requested` threads (at most the usable cores) when the `gelfusion` command
    chose the count; a user's OMP_NUM_THREADS, or `requested` None, leaves it. Returns the count."""
    import torch

    if requested is not None and os.environ.get(CHOSEN_ENV) == "1":
        torch.set_num_threads(max(1, min(requested, usable_cores())))
    return torch.get_num_threads()


@contextmanager
def policy_threads(requested: int | None):
    """`apply_train_threads` for a block (a policy's closed-loop rollouts), the process's count
    given back after it. Yields the count in force."""
    import torch

    before = torch.get_num_threads()
    try:
        yield apply_train_threads(requested)
    finally:
        torch.set_num_threads(before)


def _system_busy_ticks() -> int | None:
    """Busy jiffies of the whole machine since boot (user+nice+system+irq+softirq+steal)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in fields[1:9])
    return user + nice + system + irq + softirq + steal


def _own_ticks() -> int | None:
    """This process's user+system jiffies (all its threads)."""
    try:
        stat = Path("/proc/self/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
    return int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15 of proc(5))


class ThreadGovernor:
    """Re-picks torch's intra-op thread count from the CPU that other processes use.

    `step()` is cheap (two /proc reads at most every `interval_s`) and returns the thread count in
    force. The count is `cores - taken`, where a core is taken when others used at least
    `BUSY_CORE_FRACTION` of it over the last interval, and never below 1.
    """

    def __init__(self, max_threads: int | None = None, interval_s: float = 3.0, enabled=None):
        import torch

        self._torch = torch
        self.max_threads = max_threads or usable_cores()
        self.interval_s = interval_s
        if enabled is None:
            enabled = os.environ.get("GELFUSION_ADAPTIVE_THREADS") == "1"
        self.enabled = enabled and self.max_threads > 1 and _system_busy_ticks() is not None
        self.threads = torch.get_num_threads()
        self._last = self._sample()
        self.changes = 0

    def _sample(self) -> tuple[float, int | None, int | None]:
        return time.monotonic(), _system_busy_ticks(), _own_ticks()

    def others_cores(self, prev, now) -> float | None:
        """Cores' worth of CPU that other processes used between two samples."""
        (t0, sys0, own0), (t1, sys1, own1) = prev, now
        if None in (sys0, own0, sys1, own1) or t1 <= t0:
            return None
        hz = os.sysconf("SC_CLK_TCK")
        others = ((sys1 - sys0) - (own1 - own0)) / hz
        return max(0.0, others / (t1 - t0))

    def step(self) -> int:
        if not self.enabled:
            return self.threads
        now = self._sample()
        if now[0] - self._last[0] < self.interval_s:
            return self.threads
        others = self.others_cores(self._last, now)
        self._last = now
        if others is None:
            return self.threads
        taken = int(others + (1.0 - BUSY_CORE_FRACTION))  # round at the busy fraction
        want = max(1, min(self.max_threads, usable_cores() - taken))
        if want != self.threads:
            self._torch.set_num_threads(want)
            self.threads = want
            self.changes += 1
        return self.threads


@contextmanager
def single_threaded_children():
    """Processes started inside run one torch thread each (OpenMP reads its environment when a
    process starts): `gelfusion ablate --jobs N` runs N one-thread trainings side by side."""
    saved = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = saved
