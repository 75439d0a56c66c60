"""Shipped landmark-network weights (``*.safetensors`` with their provenance in the file's metadata).

See :data:`omnifit_model.infer.CHECKPOINTS` for the names and ``docs/model_card.md`` for how each was trained.
"""
