# irdp-train preset 'paper' written out whole: irdp-train --config configs/paper.yaml ... gives the same
# run as --preset paper. Fields are documented in docs/training.md and in their dataclasses.
window:
  horizon: 16
  n_obs_steps: 2
  rotation: euler
  relative_actions: true
  aux_target: virtual_target
  wrench_key: wrench_tcp
  fast_lag_steps: 1
  image_key: camera0_rgb
  image_hw:
  - 96
  - 96
  crop_hw:
  - 84
  - 84
  color_jitter: 0.2
  val_fraction: 0.1
  raw_wrench_samples: 0
model:
  denoiser: transformer
  force_input: fast
  d_model: 768
  n_layers: 7
  n_heads: 4
  mlp_ratio: 4
  dropout: 0.1
  vision_width: 64
  vision_keypoints: 0
  unet_dims:
  - 128
  - 256
  unet_kernel: 5
  time_dim: 128
diffusion:
  prediction: v
  train_steps: 100
  inference_steps: 8
  clip_sample: true
train:
  batch_size: 64
  lr: 0.0001
  vision_lr_scale: 0.1
  weight_decay: 0.001
  warmup_steps: 1000
  max_steps: 60000
  ema_decay: 0.999
  grad_clip: 1.0
  val_every: 500
  val_batches: 4
  ckpt_every: 1000
  log_every: 10
  workers: 2
  seed: 0
  device: auto
  threads: 0
  episodes: null
  task: null
  success_only: false
  any_task: false
variant: implicitrdp
architecture: implicitrdp
rdp:
  latent_steps: 4
  latent_dim: 4
  hidden: 128
  kl_weight: 0.001
  at_steps: 2000
  at_batch_size: 64
  at_lr: 0.001
