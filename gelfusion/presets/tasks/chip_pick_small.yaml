# Chip picking at the small size. The grip must stop within about 0.1 mm of servo squeeze
# (1.43-1.85 N at the width servo's 2000 N/m), so the gripper channel and the GelSight's force
# reading need a precision the base recipe does not give. Merged over base_small.yaml and under
# every variant by `gelfusion ablate --task chip_pick` and `gelfusion train --task chip_pick`.
# Measured on one 50-demonstration store, gelfusion, one seed, 20 test trials, 6 actions per
# chunk, on a 2-core AMD EPYC (results/README.md, "Chip picking"):
# | gripper channel      | pretraining epochs | open-loop width error | success |
# | relative, linear     | 4                  | 0.49 mm               | 2/20    |
# | relative, symlog     | 4                  | 0.39 mm               | 11/20   |
# | relative, symlog     | 16                 | 0.33 mm               | 16/20   |
policy:
  # The squeeze (command minus measured width), symlog-companded at 0.5 mm: in a 16-action
  # window it spans -32..+21 mm (a close from wide open, a release) while a hold is -0.82 mm,
  # so a linear channel gives 0.1 mm about 0.4 % of the normaliser's range.
  gripper_mode: relative
  gripper_symlog: 0.0005
train:
  # 2820 head steps. The width error of the last row by epoch: 0.55 mm at 4, 0.39 at 8, 0.33
  # at 12, moving 0.006 mm in the last epoch.
  epochs: 12
pretrain:
  # The GelSight trunk's pad-force error after 4 epochs (RMSE 0.095 log1p N, about 0.25 N at
  # the target) is wider than the band's half-width of 0.2 N; after 16 epochs it is 0.055
  # (about 0.15 N), and the wrist's chip-length R2 rises from 0.61 to 0.87.
  epochs: 16
