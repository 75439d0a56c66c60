# adapter-v3: the multi-view image adapter on the frozen compact-v2 landmark network (see docs/model_card.md); the
# shipped file is the run's best validation step (2,000).
#   omnifit train adapter --base src/omnifit_model/checkpoints/compact-v2.safetensors --config configs/model/adapter.yaml \
#       --data data/train_views --val data/val_views --out runs/adapter-v3
# (adapter-v2: --set adapter.values=tokens --set schedule.steps=1200 --set schedule.val_every=300)
# (adapter-v1, on compact-v1: --base .../compact-v1.safetensors --set schedule.steps=240 --set optim.warmup_steps=20
#  --set schedule.val_every=120 --set schedule.checkpoint_every=20; it stopped at step 132)
name: adapter
body_model: open
base: src/omnifit_model/checkpoints/compact-v2.safetensors
encoder_weights: null        # a local DINOv2 .pth for adapter.encoder: dinov2
adapter:
  encoder: cnn               # cnn (from scratch) or dinov2 (adapter.dinov2: vits14 | vitb14 | vitl14 | {fields})
  cnn_widths: [32, 64, 96, 128]
  dinov2: null
  freeze_encoder: null       # null: frozen for dinov2, trained for cnn
  image_size: 128
  heads: 4
  max_views: 8
  values: content            # content: the branches read image content only (a blank image = the base); tokens: adapter-v1/v2
views:
  min_views: 1
  max_views: 4
data:
  num_points: 5000           # the benchmark's and the pipeline's point count (the base encoder runs without gradients)
  partial_ratio: null        # the manifest's reader default (0.5)
  rotate: yaw
  num_workers: 0
  val_samples: 48
  val_points: 5000
optim:
  batch_size: 8
  lr: 1.0e-3
  weight_decay: 0.05
  warmup_steps: 50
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
  steps: 2400                # adapter-v3: about 60 min wall on the 2-core CPU (5.5-6 samples/s)
  log_every: 10
  checkpoint_every: 100
  val_every: 400
  seed: 0
