# GelFusion (full): vision-led cross-attention over [F_v, F_T^l, F_T^r], plus F_dyn and proprioception.
description: GelFusion - vision-led cross-attention fusion with the dynamic tactile channel
policy:
  fusion:
    type: cross_attention
  use_dynamic: true
