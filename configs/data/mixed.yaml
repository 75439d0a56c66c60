# The training mix: tight and loose clothing, daily and diverse poses, single-view partial clouds
# from a viewer and from a noisy depth sensor, and scale-distorted observations.
# Every sample stores both its full and its partial cloud; the reader picks the partial one
# for 50 % of the samples (reader.partial_ratio, the default of ShardDataset for this folder).
# Sample i's component comes from (seed, i) only (see the manifest's seed_rule).
#   omnifit data generate --config configs/data/mixed.yaml --out data/mixed --workers 2
#   omnifit data generate --config configs/data/mixed.yaml --out data/mixed --executor ray --address auto
name: mixed
num_samples: 250000
samples_per_shard: 256
seed: 3
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # shared base of every component (omnifit_data.synth.sample.SynthConfig)
  num_points: 20000
  num_partial: 10000
  image_size: 256
  num_landmarks: 600
mix:
  - {name: cape_daily, weight: 0.35, synth: {preset: cape_like}}
  - {name: dress_diverse, weight: 0.35, synth: {preset: 4ddress_like}}
  - {name: cape_depth, weight: 0.15, synth: {preset: cape_like, pose_preset: diverse, partial_mode: depth}}
  - {name: dress_scaled, weight: 0.15, synth: {preset: 4ddress_like, scale_distortion: [0.3, 3.0]}}
reader:                    # recorded in the manifest; ShardDataset(partial_ratio=None) reads partial_ratio from it
  partial_ratio: 0.5
  num_points: [5000, 20000]
  rotate: yaw
