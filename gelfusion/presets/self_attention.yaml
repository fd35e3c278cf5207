# ManiWAV-style baseline: a TransformerEncoderLayer over the modality tokens [F_v, F_T^l, F_T^r].
description: Self-attention fusion (TransformerEncoderLayer over modality tokens)
policy:
  fusion:
    type: self_attention
    num_heads: 8
  use_dynamic: true
