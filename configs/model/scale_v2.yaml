# scale-v2 (in training; docs/model_card.md): scale-v1's architecture on compact-v3's data (train_v3 and
# train_v3_extra: rest statures 0.93-2.3 m, children's proportions, bare bodies), from scale-v1's weights.
#   OMP_NUM_THREADS=1 nice -n 19 omnifit train scale --config configs/model/scale_v2.yaml --data data/train_v3 \
#     --data data/train_v3_extra --val data/val_compact --out runs/scale-v2 --init src/omnifit_model/checkpoints/scale-v1.safetensors
name: scale-v2
model:
  num_tokens: 48
  group_size: 32
  dim: 96
  heads: 4
  encoder_depth: 3
  mlp_ratio: 3.0
  tokenizer_hidden: 32
  init_scale: 0.93
data:
  num_points: [1536, 2048]
  partial_ratio: null        # the manifests' reader default (0.5)
  rotate: yaw
  num_workers: 0
  val_samples: 256
  val_points: 2048
optim:
  batch_size: 32
  lr: 5.0e-4                 # half of scale-v1's: a warm start
  weight_decay: 0.05
  warmup_steps: 100
  min_lr_ratio: 0.05
  grad_clip: 1.0
  amp: auto
loss:
  huber_delta: 0.02
augment:
  metric_scale: null
schedule:
  steps: 6000
  log_every: 20
  checkpoint_every: 100
  val_every: 250
  seed: 0
