"""Training of the landmark network: config, losses, checkpoints, the loop (see :mod:`omnifit_model.train.loop`)."""
