# `make demo`: the -mini benchmark (both presets, full and partial clouds), every available method,
# a fresh leaderboard and the three reports in runs/demo/. Budget: <= 10 minutes on a 2-core machine.
name: demo
db: runs/demo/leaderboard.sqlite
work: runs/demo/work
alignment: none
workers: 2
executor: local
plausibility: true
splits: [synth-cape-v1-mini, synth-cape-v1-mini-partial, synth-4ddress-v1-mini, synth-4ddress-v1-mini-partial]
methods:
  oracle-landmarks: {fit: fast}
  mean-body: {}
  scan-icp:
    # the demo's shorter schedule: two thirds of ScanOptions' default Adam steps (120 of 180), smaller
    # vertex and point subsets (the nearest-neighbour search, B x V x N, is most of the cost), the known
    # up axis (4 facings tried instead of 8). Full runs use configs/eval/default.yaml.
    up: [0, 1, 0]
    batch_size: 4
    steps: [20, 35, 40, 25]
    body_vertices: 600
    fine_vertices: 1000
    cloud_points: 1000
  omnifit-compact: {checkpoint: default, batch_size: 8}
  omnifit-compact+refine: {checkpoint: default, batch_size: 8}   # + refinement against the cloud (about 1 s a cloud)
