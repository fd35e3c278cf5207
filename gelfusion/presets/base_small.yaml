# The paper's structure at CPU size: same encoders, fusion and UNet layout, narrower and on smaller
# images (config.SIZES["small"]: 96 px wrist, 64 px GelSight), random init. Merged under every
# variant for `--size small`.
policy:
  n_obs_steps: 2
  tactile_obs_steps: 2
  action_horizon: 16
  action_mode: relative
  vision:
    # Diffusion Policy's from-scratch wrist encoder (ResNet-18, GroupNorm, 32 spatial-softmax
    # keypoints, Linear to 128), not the paper's CLIP ViT: at 96 px the insertion peg is ~3 px wide,
    # and trained on the same 40 noisy insertion episodes to regress the peg tip in the TCP frame
    # (`gelfusion pretrain`, 4 epochs), the ResNet reached R2 0.30 / 0.79 / 0.79 (x / y / z, RMSE
    # 13 / 8 / 19 mm) where the 4-block ViT below reached 0.05 / -0.01 / 0.34. The ViT stays a row:
    # policy.vision.backbone=vit.
    backbone: resnet18_spatial
    resnet_width: 16
    keypoints: 32
    output_stride: 16  # the last stage dilated: a 6 x 6 keypoint map at 96 px (3 x 3 otherwise)
    embed_dim: 128
    model_name: vit_base_patch16_clip_224.openai  # backbone vit: the CLIP ViT block layout, shrunk
    pretrained: false
    patch_size: 16   # backbone vit: 6 x 6 tokens + CLS at 96 px
    depth: 4
    num_heads: 2     # head size 64 as in CLIP (bf16 attention with 32-wide heads ran 1.5x slower)
  tactile:
    backbone: resnet18
    resnet_width: 16
    pool_head_dim: 32
    vit:
      model_name: vit_base_patch16_clip_224.openai
      pretrained: false
      patch_size: 8
      embed_dim: 128
      depth: 4
      num_heads: 2
  fusion:
    type: cross_attention
  use_dynamic: true
  unet:
    down_dims: [64, 128, 256]
    kernel_size: 5
    n_groups: 8
    step_embed_dim: 64
  diffusion:
    scheduler: ddim
    num_train_timesteps: 50
    num_inference_steps: 16
    # x0 ("sample") prediction, not DP's epsilon: in a CPU budget of a few epochs it learns ~5x
    # faster. Wipe, 50 demos, 1200 steps of batch 16, open-loop xyz error of the first 6 actions on
    # validation windows: epsilon 16.7 / 32.1 / 13.9 mm (jagged, seed-driven chunks), sample
    # 4.4 / 4.2 / 3.1 mm. The paper size keeps epsilon (DP's choice at GPU budgets).
    prediction_type: sample
train:
  lr: 3.0e-4
  vision_lr: 3.0e-5
  # Many small steps beat few large ones at this budget: at an equal number of samples seen
  # (19k), batch 16 reached 16.7 mm where batch 64 (300 steps) was at 28.3 mm (epsilon runs).
  batch_size: 16
  epochs: 4  # ~1500 steps on a 50-demo wipe store: ~10 min per variant on one CPU thread
  warmup_steps: 50
  mixed_precision: auto
  # One thread: this network's ops are too small to share. `benchmarks/train_step.py` on a 2-core
  # EPYC without AMX, batch 16, OMP_WAIT_POLICY=PASSIVE (the command's): frozen encoders 108
  # samples/s at 1 thread vs 81 at 2, end to end 27.8 vs 25.3; at batch 64 (frozen) 246 vs 210.
  # `gelfusion eval` of the demo's policy (3 wipe trials, 4 actions per chunk, idle, process start
  # included): 33-34 s at 1 thread, 55-62 s at 2.
  cpu_threads: 1
data:
  cache_images: true
