# Variant: ResNet-34 (from scratch, GroupNorm) as the GelSight encoder.
description: GelFusion with ResNet-34 tactile encoders
policy:
  tactile:
    backbone: resnet34
