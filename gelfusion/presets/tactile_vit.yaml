# UMI-style variant: a ViT CLS token per GelSight frame (ViT-B/16 at paper size, the small ViT at small size).
description: GelFusion with ViT (CLS token) tactile encoders
policy:
  tactile:
    backbone: vit
