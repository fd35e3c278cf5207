# Baseline: no attention, the condition is concat(F_v, F_T^l, F_T^r, F_dyn, proprioception).
description: Concatenation fusion of vision, tactile and dynamic features
policy:
  fusion:
    type: concat
  use_dynamic: true
