# Diffusion Policy baseline: the wrist camera and proprioception only (no GelSight input at all).
description: Vision only (Diffusion Policy) - F_v and proprioception
policy:
  fusion:
    type: none
  use_dynamic: false
