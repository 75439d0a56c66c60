name: compact
body_model: open
model:
  num_landmarks: 600
  num_tokens: 96
  group_size: 32
  dim: 96
  heads: 4
  encoder_depth: 2
  decoder_depth: 1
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
  lr: 0.001
  weight_decay: 0.05
  betas:
  - 0.9
  - 0.999
  warmup_steps: 200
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
  steps: 3200
  log_every: 10
  checkpoint_every: 100
  val_every: 250
  seed: 0
