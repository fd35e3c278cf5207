"""GelFusion as a LeRobot policy plugin: importing this package registers the `gelfusion` policy
type (LeRobot imports it by its distribution name, `lerobot_policy_gelfusion`)."""

from .configuration_gelfusion import GelFusionConfig
from .modeling_gelfusion import GelFusionPolicy, load_gelfusion_policy, save_as_gelfusion
from .processor_gelfusion import make_gelfusion_pre_post_processors

__all__ = [
    "GelFusionConfig",
    "GelFusionPolicy",
    "load_gelfusion_policy",
    "make_gelfusion_pre_post_processors",
    "save_as_gelfusion",
]
