# 4D-DRESS-like set: loose garments (skirts, dresses, coats), diverse poses.
#   omnifit data generate --config configs/data/4ddress_like.yaml --out data/4ddress_like --workers 2
name: 4ddress_like
num_samples: 10000
samples_per_shard: 64
seed: 2
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # omnifit_data.synth.sample.SynthConfig
  preset: 4ddress_like     # pose_preset defaults to "diverse"
  num_points: 20000
  num_partial: 10000
  image_size: 256
  partial_mode: view
  num_landmarks: 600
