name: compact-v3
body_model: open
model:
  num_landmarks: 600
  num_tokens: 128
  group_size: 32
  dim: 128
  heads: 4
  encoder_depth: 4
  decoder_depth: 2
  mlp_ratio: 4.0
  tokenizer_hidden: 64
  head: vote
landmarks:
  count: 600
  allocation: null
  seed: 0
data:
  num_points:
  - 5000
  - 10000
  partial_ratio: null
  rotate: yaw
  num_workers: 0
  val_samples: 128
  val_points: 5000
optim:
  batch_size: 16
  lr: 0.0005
  weight_decay: 0.05
  betas:
  - 0.9
  - 0.999
  warmup_steps: 300
  min_lr_ratio: 0.05
  grad_clip: 1.0
  amp: auto
loss:
  l1: 1.0
  anchor: 0.05
  anchor_sigma: 0.05
  vote: 1.0
  spread: 0.05
schedule:
  steps: 20000
  log_every: 10
  checkpoint_every: 50
  val_every: 150
  seed: 3
augment:
  tilt_prob: 0.3
  tilt_deg: 12.0
  drop_prob: 0.15
  drop_radius: 0.04
  hole_prob: 0.2
  holes:
  - 1
  - 3
  hole_radius:
  - 0.03
  - 0.1
  noise_prob: 0.4
  noise_sigma:
  - 0.001
  - 0.006
init_from: src/omnifit_model/checkpoints/compact-v2.safetensors
