# Training set of the shipped compact landmark model (compact-v1, compact-v2): tight and loose clothing,
# daily and diverse poses; every sample stores its full and its single-view partial cloud and the
# trainer reads the partial one for 50 % of the samples. Sized for the 2-core CPU budget:
# 3,072 samples, about 1.8 GB, about 8 minutes with --workers 2 on an idle machine.
#   omnifit data generate --config configs/data/train_compact.yaml --out data/train_compact --workers 2
name: train_compact
num_samples: 3072
samples_per_shard: 128
seed: 10
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # shared base of every component (omnifit_data.synth.sample.SynthConfig)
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
