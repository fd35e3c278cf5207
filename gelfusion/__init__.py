"""gelfusion: visuotactile diffusion policies (GelFusion, CoRL 2025)."""

__version__ = "0.1.0"
