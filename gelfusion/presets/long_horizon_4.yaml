# Baseline: 4 GelSight frames in the geometric channel instead of a dynamic channel.
description: Tactile horizon 4 frames, no dynamic channel
policy:
  fusion:
    type: cross_attention
  tactile_obs_steps: 4
  use_dynamic: false
