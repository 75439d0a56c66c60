# Tiny run for tests and the demo: 4 small samples in 2 shards (seconds on a laptop).
#   omnifit data generate --config configs/data/smoke.yaml --out data/smoke --workers 2
name: smoke
num_samples: 4
samples_per_shard: 2
seed: 0
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # omnifit_data.synth.sample.SynthConfig
  preset: cape_like
  num_points: 2000
  num_partial: 1000
  image_size: 64
  num_landmarks: 600
