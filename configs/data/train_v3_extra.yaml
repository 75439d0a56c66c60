# The bodies train_v3 lacks, trained beside it (omnifit train landmarks --data data/train_v3
# --data data/train_v3_extra): children (shape: child, anny's children of ages 4-17 projected on the open
# model, src/omnifit_data/body/open_model/children.npz) in both presets' outfits, and bare bodies (no
# garments: no shoes, no hair) of adults, children and wide shapes, in daily and hard poses. Every train_v3
# body wears shoes, so the network put a bare sole about 1 cm above the cloud (bench_extremes: bare adults
# 1.4 cm short). Root seed 42: no other config uses it; the pinned evaluation splits' seeds are >= 2^63.
# 2,048 samples, about 0.95 GB.
#   nice -n 19 omnifit data generate --config configs/data/train_v3_extra.yaml --out data/train_v3_extra --workers 2
name: train_v3_extra
num_samples: 2048
samples_per_shard: 128
seed: 42
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # as train_v3's
  num_points: 10000
  num_partial: 5000
  image_size: 128
  num_landmarks: 600
mix:
  - {name: cape_child, weight: 0.25, synth: {preset: cape_like, shape: child}}
  - {name: dress_child, weight: 0.20, synth: {preset: 4ddress_like, shape: child}}
  - {name: bare_daily, weight: 0.20, synth: {preset: cape_like, garments: []}}
  - {name: bare_hard, weight: 0.12, synth: {preset: cape_like, pose_preset: hard, garments: []}}
  - {name: bare_child, weight: 0.13, synth: {preset: cape_like, shape: child, garments: []}}
  - {name: bare_wide, weight: 0.10, synth: {preset: cape_like, shape: wide, garments: []}}
reader:
  partial_ratio: 0.5
  num_points: [5000, 10000]
  rotate: yaw
