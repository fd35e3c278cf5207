# Ablation: GelFusion without the dynamic channel F_dyn.
description: GelFusion without the dynamic tactile channel
policy:
  fusion:
    type: cross_attention
  use_dynamic: false
