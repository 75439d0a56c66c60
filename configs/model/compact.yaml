# compact-v2 (and compact-v1, the same run at step 2,600): the shipped landmark model, sized for 2 CPU cores (docs/model_card.md).
#   omnifit train landmarks --config configs/model/compact.yaml --data data/train_compact --val data/val_compact --out runs/compact-v1
name: compact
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
landmarks: {count: 600, seed: 0}
data:
  num_points: [5000, 10000]
  partial_ratio: null        # the manifest's reader default (0.5 for train_compact)
  rotate: yaw
  num_workers: 0
  val_samples: 128
  val_points: 5000
optim:
  batch_size: 16
  lr: 1.0e-3
  weight_decay: 0.05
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
  steps: 4400               # the shipped run: 4,400 steps with recorded schedule changes (2400 -> 1400 at step 290, -> 1200 at 761, -> 3200 at 1200, -> 2600 at 1400, -> 4400 at 2600; docs/model_card.md); compact-v2 is its best validation step, 4,250
  log_every: 10
  checkpoint_every: 100
  val_every: 250
  seed: 0
