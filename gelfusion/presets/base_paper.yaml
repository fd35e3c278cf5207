# Network sizes of the paper (Sec. 3): images of config.SIZES["paper"] (224 px), CLIP ViT-B/16,
# ResNet-18 + AttentionPool2d, ConditionalUnet1D 256/512/1024. Merged under every variant file
# for `--size paper`.
policy:
  n_obs_steps: 2
  tactile_obs_steps: 2
  action_horizon: 16
  action_mode: relative
  vision:
    model_name: vit_base_patch16_clip_224.openai
    pretrained: true
  tactile:
    backbone: resnet18
    resnet_width: 64
    vit:
      model_name: vit_base_patch16_clip_224.openai
      pretrained: true
  fusion:
    type: cross_attention
  use_dynamic: true
  unet:
    down_dims: [256, 512, 1024]
    kernel_size: 5
    n_groups: 8
    step_embed_dim: 128
  diffusion:
    scheduler: ddim
    num_train_timesteps: 50
    num_inference_steps: 16
train:
  lr: 3.0e-4
  vision_lr: 3.0e-5
  batch_size: 64
  epochs: 50
  mixed_precision: auto
