# The paper's sizes: a 16-block PointBERT encoder (384-d, 6 heads) and a 24-block Perceiver decoder,
# AdamW at 5e-5, batch 20 per GPU, [5k, 20k] points, 50 % partial clouds; for GPU users.
#   torchrun --nproc_per_node 8 -m omnifit train landmarks --config configs/model/paper.yaml --data DATA --val VAL --out runs/paper
name: paper
body_model: open
model:
  num_landmarks: 600
  num_tokens: 256
  group_size: 32
  dim: 384
  heads: 6
  encoder_depth: 16
  decoder_depth: 24
  mlp_ratio: 4.0
  tokenizer_hidden: 128
  head: vote
landmarks: {count: 600, seed: 0}
data:
  num_points: [5000, 20000]
  partial_ratio: null
  rotate: yaw
  num_workers: 8
  val_samples: 512
  val_points: 5000
optim:
  batch_size: 20
  lr: 5.0e-5
  weight_decay: 0.05
  warmup_steps: 2000
  min_lr_ratio: 0.01
  grad_clip: 1.0
  amp: auto
loss:
  l1: 1.0
  anchor: 0.05
  anchor_sigma: 0.05
  vote: 1.0
  spread: 0.05
schedule:
  steps: 200000
  log_every: 50
  checkpoint_every: 2000
  val_every: 5000
  seed: 0
