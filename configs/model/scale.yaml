# scale-v1: the shipped scale predictor, sized for a loaded 2-core CPU (see docs/model_card.md).
#   omnifit train scale --config configs/model/scale.yaml --data data/train_compact --val data/val_compact --out runs/scale-v1
name: scale
model:
  num_tokens: 48
  group_size: 32
  dim: 96
  heads: 4
  encoder_depth: 3
  mlp_ratio: 3.0
  tokenizer_hidden: 32
  init_scale: 0.93           # the training data's median box size (metres per normalised unit)
data:
  num_points: [1536, 2048]
  partial_ratio: null        # the manifest's reader default (0.5 for train_compact)
  rotate: yaw
  num_workers: 0
  val_samples: 256
  val_points: 2048
optim:
  batch_size: 32
  lr: 1.0e-3
  weight_decay: 0.05
  warmup_steps: 50
  min_lr_ratio: 0.05
  grad_clip: 1.0
  amp: auto
loss:
  huber_delta: 0.02
augment:
  metric_scale: null         # U(lo, hi) isotropic resizing of the targets: measured harmful (docs/model_card.md)
schedule:
  steps: 300                 # scale-v1: steps 450 until step 251 (recorded in its metadata; the machine was loaded ~7)
  log_every: 10
  checkpoint_every: 50
  val_every: 75
  seed: 0
