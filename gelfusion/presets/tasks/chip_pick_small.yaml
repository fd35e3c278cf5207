# Chip picking at the small size: the grip must stop within about 0.1 mm of servo squeeze
# (1.43-1.85 N at the width servo's 2000 N/m), so the gripper channel and the GelSight's force
# reading need a precision the base recipe does not give. Merged over base_small.yaml and under
# every variant by `gelfusion ablate --task chip_pick` and `gelfusion train --task chip_pick`.
# Measured on the 50-demonstration store, one seed, 20 test trials, 6 actions per chunk
# (results/README.md, "Chip picking"):
policy:
  # The squeeze (command minus measured width), symlog-companded at 0.5 mm: the width's range
  # in a window spans -32..+21 mm (a close from wide open, a release), the hold is -0.82 mm.
  # 12 head epochs, encoders pretrained 4 epochs: open-loop width error 0.49 mm absolute-
  # relative, 0.39 mm symlog; success 2/20 -> 11/20 (all failures broken).
  gripper_mode: relative
  gripper_symlog: 0.0005
train:
  epochs: 12  # 2820 steps; at 4 epochs the width error was still 1.18 mm and falling
pretrain:
  # The GelSight trunk's pad-force error at 4 epochs (0.095 log1p N, about 0.25 N at the
  # target) is wider than the band's half-width (0.2 N); at 16 epochs it is 0.055 (0.15 N).
  epochs: 16
