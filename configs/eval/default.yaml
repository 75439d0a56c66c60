# Default evaluation settings (omnifit eval run / submit / report read this unless --config names another).
#   omnifit eval run --method scan-icp --split synth-cape-v1-mini
#   omnifit eval run --config configs/eval/default.yaml --method oracle-landmarks --split synth-4ddress-v1-mini-partial
#   omnifit eval run --method mean-body --split 4ddress-test-ratio10 --protocol etch --body-models ~/body_models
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
splits:                             # reader options of the real splits, by source or split name (flags override)
  4ddress:                          # 4ddress-test-ratio10 (protocol paper), 4ddress-test-ratio10-etch (protocol etch), ...
    root: null                      # null: $OMNIFIT_DATA/4d-dress
    body_models: null               # null: $OMNIFIT_BODY_MODELS (smplx/SMPLX_{MALE,FEMALE,NEUTRAL}.npz, smpl/...)
    sampling: null                  # null: poisson on the cleaned scan (paper), ETCH's sample_surface (etch)
  cape:                             # cape-test (paper), cape-test-etch (etch), cape-test-all[-etch]
    root: null                      # null: $OMNIFIT_DATA/cape
    smpl_model: null                # null: {body_models}/smpl (SMPL_MALE.pkl, basicmodel_m_lbs_10_207_0_v1.0.0.pkl, male/model.pkl)
    smplx_fits: null                # your SMPL-X fits for V2V under paper (CAPE ships no SMPL-X ground truth)
