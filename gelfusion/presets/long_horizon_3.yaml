# Baseline: 3 GelSight frames in the geometric channel instead of a dynamic channel.
description: Tactile horizon 3 frames, no dynamic channel
policy:
  fusion:
    type: cross_attention
  tactile_obs_steps: 3
  use_dynamic: false
