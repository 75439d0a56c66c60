# Default evaluation settings (omnifit eval run / submit / report read this unless --config names another).
#   omnifit eval run --method scan-icp --split synth-cape-v1-mini
#   omnifit eval run --config configs/eval/default.yaml --method oracle-landmarks --split synth-4ddress-v1-mini-partial
name: default
db: runs/eval/leaderboard.sqlite    # the SQLite leaderboard
work: runs/eval/work                # per-sample prediction cache (resume)
alignment: none                     # none | root | procrustes
workers: 1                          # local processes (or Ray CPUs with executor: ray)
executor: local                     # local | ray
plausibility: true                  # outside-clothing share where the split has the clothed surface
methods:                            # options per method (omnifit_eval.methods)
  oracle-landmarks: {fit: fast}     # fast | paper
  mean-body: {}
  scan-icp:                         # omnifit_model.fitting.ScanOptions fields + up / batch_size / seed
    up: [0, 1, 0]                   # the synthetic splits (and CAPE, 4D-DRESS) are Y-up
    batch_size: 4
  omnifit-compact: {checkpoint: default, batch_size: 8}
  omnifit-compact+refine: {checkpoint: default, batch_size: 8}   # + refinement against the cloud (about 1 s a cloud)
