# Training set of the multi-view image adapters (adapter-v1, adapter-v2, adapter-v3): the train_compact mix plus 4 yaw-spaced
# orthographic renders per sample (front, left, back, right; views[0] is the front view). Its own
# root seed (train_compact: 10, val_compact: 11). 1,024 samples.
#   omnifit data generate --config configs/data/train_views.yaml --out data/train_views --workers 2
name: train_views
num_samples: 1024
samples_per_shard: 128
seed: 30
body_model: open
generator: omnifit_data.synth.sample:make_sample
filter: auto
synth:                     # shared base of every component (omnifit_data.synth.sample.SynthConfig)
  num_points: 10000
  num_partial: 5000
  image_size: 128
  num_landmarks: 600
  render_views: 4
mix:
  - {name: cape_daily, weight: 0.5, synth: {preset: cape_like}}
  - {name: dress_diverse, weight: 0.5, synth: {preset: 4ddress_like}}
reader:
  partial_ratio: 0.5
  num_points: [5000, 10000]
  rotate: yaw
