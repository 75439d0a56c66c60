# CAPE-like set: tight daily clothing (t-shirts, shirts, trousers, shorts), daily poses.
#   omnifit data generate --config configs/data/cape_like.yaml --out data/cape_like --workers 2
name: cape_like
num_samples: 10000
samples_per_shard: 64
seed: 1
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # omnifit_data.synth.sample.SynthConfig
  preset: cape_like        # pose_preset defaults to "daily"
  num_points: 20000
  num_partial: 10000
  image_size: 256
  partial_mode: view
  num_landmarks: 600
