# Peg insertion at the small size. The grasp and the carry are defined in the world frame (the
# table, the peg's height, the box's top), so the policy needs to know its own height, which a
# real arm reports from its joints. Merged over base_small.yaml and under every variant by
# `gelfusion ablate --task insertion` and `gelfusion train --task insertion`.
# Measured on one 50-demonstration store (120-degree lens), encoders pretrained on 60 episodes
# for 16 epochs, 12 head epochs, 20 test trials, on a 2-core AMD EPYC (results/insertion/
# investigation.md, section 6):
# | action_mode         | trials with the TCP below 50 mm | median lowest TCP (expert: 72 mm) |
# | relative, gelfusion | 13/20                           | 16 mm                             |
# | relative, vision    | 15/20                           | 30 mm                             |
# | absolute, gelfusion | 0/20                            | 72 mm                             |
# | absolute, vision    | 0/20                            | 72 mm                             |
policy:
  # Diffusion Policy's absolute poses. In UMI's relative representation the proprioception is
  # the pose relative to the current one, so only the wrist image tells the height above the
  # table, and the policy descended past the grasp height in most trials.
  action_mode: absolute
train:
  epochs: 12
pretrain:
  # The rows above used encoders pretrained for 16 epochs on 60 episodes (18.7 min): peg tip R2
  # 0.81 / 0.51 (x / y), target hole 0.41 / 0.59. At the 90-degree lens the peg's R2 was still
  # rising between 4 and 8 epochs (investigation.md, section 5), so the default 4 is short.
  epochs: 16
  # Noise only in the expert's free-space phases (1 cm bursts, as `collect --dart-noise`), so the
  # noisy episodes run to their end (72 % against 25 % at 3 mm in every phase), and every phase
  # weighed alike. On the same 60 scenarios and 16 epochs (678 s of training against 1036), the
  # frozen features tell the grasp point's offset to 5-8 mm between 1 and 5 cm from it, where the
  # old ones were no better than the offsets' spread, and the image policies of section 13's recipe
  # grasp and carry the peg in 18 of 20 test trials at 6 actions per chunk (3 and 7 before;
  # results/insertion/investigation.md, section 14).
  noise: 0.01
  noise_phases: free_space
  balance_phases: true
