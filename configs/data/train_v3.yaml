# Training set of compact-v3 (docs/model_card.md): 4x train_compact's bodies, with the tail families
# oversampled. Half the mix is train_compact's (tight clothing in daily poses, loose clothing in diverse
# poses); the rest draws the "hard" pose preset (overhead stretches, deep forward bends, floor sits, deep
# kneels, crossed legs: 77 % of its draws), long garments (dresses, coats) over those poses, and "wide"
# shapes (rest statures 1.0-2.3 m, coefficients beyond N(0, I)). Root seed 40: no other config uses it,
# and the pinned evaluation splits' seeds are >= 2^63 (omnifit_eval.datasets.synthetic).
# 12,288 samples, about 7 GB.
#   nice -n 19 omnifit data generate --config configs/data/train_v3.yaml --out data/train_v3 --workers 2
name: train_v3
num_samples: 12288
samples_per_shard: 128
seed: 40
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # shared base of every component (omnifit_data.synth.sample.SynthConfig)
  num_points: 10000
  num_partial: 5000
  image_size: 128
  num_landmarks: 600
mix:
  - {name: cape_daily, weight: 0.25, synth: {preset: cape_like}}
  - {name: dress_diverse, weight: 0.25, synth: {preset: 4ddress_like}}
  - {name: cape_hard, weight: 0.12, synth: {preset: cape_like, pose_preset: hard}}
  - {name: dress_hard, weight: 0.14, synth: {preset: 4ddress_like, pose_preset: hard}}
  - {name: long_dress_hard, weight: 0.05, synth: {preset: 4ddress_like, pose_preset: hard, garments: [shoes, dress, hair_long]}}
  - {name: long_coat_hard, weight: 0.05, synth: {preset: 4ddress_like, pose_preset: hard, garments: [shoes, wide_trousers, coat, hair_short]}}
  - {name: cape_wide, weight: 0.07, synth: {preset: cape_like, shape: wide}}
  - {name: dress_wide, weight: 0.07, synth: {preset: 4ddress_like, pose_preset: hard, shape: wide}}
reader:
  partial_ratio: 0.5
  num_points: [5000, 10000]
  rotate: yaw
