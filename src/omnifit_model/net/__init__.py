"""The landmark network, the scale network and the image adapter: their layers, configs and weights files.

Nothing here imports the trainer (``omnifit_model.train``); see docs/architecture.md.
"""
