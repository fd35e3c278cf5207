"""User-facing errors: each one is printed by the CLI as a single line, without a traceback."""


class GelfusionError(Exception):
    """Base class: a mistake in user input (file, field, value), reported in one line."""


class ConfigError(GelfusionError):
    """A bad preset, field name or value."""


class DatasetError(GelfusionError):
    """A missing, corrupt or mismatched episode store."""


class ObservationError(GelfusionError):
    """An observation whose keys, shapes or dtypes do not match the policy's schema."""


class CheckpointError(GelfusionError):
    """A corrupt, missing or incompatible checkpoint."""


class SimError(GelfusionError):
    """The simulation cannot run (rendering backend missing, bad task name, ...)."""


class HardwareError(GelfusionError):
    """A sensor or robot that cannot be opened or misbehaves."""


class TrainingError(GelfusionError):
    """Training diverged (a NaN or infinite loss or weights) or its run directory is in use."""
