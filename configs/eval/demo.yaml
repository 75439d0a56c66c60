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
    # the demo's shorter schedule: half the Adam steps of ScanOptions' default (180), smaller vertex and
    # point subsets, the known up axis (4 facings tried instead of 8). About 3.5x cheaper per sample
    # than the default; full runs use configs/eval/default.yaml.
    up: [0, 1, 0]
    batch_size: 4
    steps: [20, 35, 40, 25]
    fine_vertices: 1500
    cloud_points: 1500
  omnifit-compact: {checkpoint: default, batch_size: 8}
