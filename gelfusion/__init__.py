"""gelfusion: visuotactile diffusion policies (GelFusion, CoRL 2025).

Importing the package registers the simulated tasks with gymnasium, so that
`import gelfusion; gym.make("gelfusion/Wipe-v0")` works (registration stores names only).
"""

__version__ = "0.1.0"

import gelfusion.sim.tasks as _tasks  # noqa: E402,F401  (registers gelfusion/<Task>-v0)
