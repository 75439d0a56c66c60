# Validation set of the compact landmark model (checkpoint selection only; the held-out test
# numbers come from the evaluation splits). Same mix as train_compact.yaml, another root seed.
#   omnifit data generate --config configs/data/val_compact.yaml --out data/val_compact --workers 2
name: val_compact
num_samples: 256
samples_per_shard: 128
seed: 11
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:
  num_points: 10000
  num_partial: 5000
  image_size: 128
  num_landmarks: 600
mix:
  - {name: cape_daily, weight: 0.5, synth: {preset: cape_like}}
  - {name: dress_diverse, weight: 0.5, synth: {preset: 4ddress_like}}
reader:
  partial_ratio: 0.5
  num_points: [5000, 10000]
  rotate: yaw
