# compact-v3: compact-v2's architecture (1.75 M parameters, 3.5 MB fp16), warm-started from compact-v2's
# weights, trained on train_v3 (4x the bodies, the tail families oversampled) with the scan augmentations,
# one long cosine (docs/model_card.md, "compact-v3"). Resumable; rerun the same command to continue (one
# thread: on a shared 2-core machine it trains 2.5x faster than two, and spends a third of the CPU per step):
#   OMP_NUM_THREADS=1 nice -n 19 omnifit train landmarks --config configs/model/compact_v3.yaml \
#     --data data/train_v3 --val data/val_compact --out runs/compact-v3 --allow-incomplete
name: compact-v3
body_model: open
init_from: src/omnifit_model/checkpoints/compact-v2.safetensors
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
  partial_ratio: null        # the manifest's reader default (0.5 for train_v3)
  rotate: yaw
  num_workers: 0
  val_samples: 128           # the first 128 of val_compact, as compact-v1/-v2's curve
  val_points: 5000
optim:
  batch_size: 16
  lr: 5.0e-4                 # half of compact's peak: a warm start from a converged-at-the-floor network
  weight_decay: 0.05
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
augment:                     # omnifit_model.train.augment: what real scans have
  tilt_prob: 0.3
  tilt_deg: 12.0
  drop_prob: 0.15
  drop_radius: 0.04
  hole_prob: 0.2
  holes: [1, 3]
  hole_radius: [0.03, 0.10]
  noise_prob: 0.4
  noise_sigma: [0.001, 0.006]
schedule:
  steps: 20000               # ~320,000 samples: about 12 h of this 2-core machine at 7-8 samples/s
  log_every: 10
  checkpoint_every: 50
  val_every: 150            # every 5 min at 7.5 samples/s, 10-20 min on a shared machine (250 at first: recipe_changes)
  seed: 3
