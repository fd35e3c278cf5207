"""Compatibility names for `gelfusion.eval` (the evaluation package) and `gelfusion.envs`."""

from gelfusion.envs import make_env
from gelfusion.eval import aggregate, evaluate, wilson_interval

__all__ = ["aggregate", "evaluate", "make_env", "wilson_interval"]
