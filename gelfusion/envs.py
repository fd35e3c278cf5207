"""The one constructor of the simulated tasks' environments, and the rate they are stepped at.

Collection and evaluation build every env here, so a task is made the same way for its
demonstrations and for its rollouts.
"""

from __future__ import annotations

import gymnasium as gym

from gelfusion.config import DEFAULT_SIZE
from gelfusion.sim.tasks import get_task

CONTROL_HZ = 10  # env steps per second of every task: demonstrations, rollouts, plots


def make_env(task: str, *, size: str = DEFAULT_SIZE, **kwargs):
    """The task's gymnasium env at a size of `config.SIZES` (without gymnasium's checker)."""
    return gym.make(get_task(task).env_id, size=size, disable_env_checker=True, **kwargs)
