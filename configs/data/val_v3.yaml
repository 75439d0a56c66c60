# Validation set of compact-v3's new families only (docs/model_card.md): the "hard" poses in tight and
# loose clothing, long garments over them, and "wide" shapes (rest statures 1.0-2.3 m). It measures what
# train_v3's new data buys where val_compact (train_compact's mix) cannot see it; checkpoint selection
# stays on val_compact. Root seed 41: no other config uses it.
#   nice -n 19 omnifit data generate --config configs/data/val_v3.yaml --out data/val_v3 --workers 2
name: val_v3
num_samples: 256
samples_per_shard: 128
seed: 41
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:
  num_points: 10000
  num_partial: 5000
  image_size: 128
  num_landmarks: 600
mix:
  - {name: cape_hard, weight: 0.25, synth: {preset: cape_like, pose_preset: hard}}
  - {name: dress_hard, weight: 0.25, synth: {preset: 4ddress_like, pose_preset: hard}}
  - {name: long_dress_hard, weight: 0.1, synth: {preset: 4ddress_like, pose_preset: hard, garments: [shoes, dress, hair_long]}}
  - {name: long_coat_hard, weight: 0.1, synth: {preset: 4ddress_like, pose_preset: hard, garments: [shoes, wide_trousers, coat, hair_short]}}
  - {name: cape_wide, weight: 0.15, synth: {preset: cape_like, shape: wide}}
  - {name: dress_wide, weight: 0.15, synth: {preset: 4ddress_like, pose_preset: hard, shape: wide}}
reader:
  partial_ratio: 0.5
  num_points: [5000, 10000]
  rotate: yaw
