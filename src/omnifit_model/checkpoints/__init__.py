"""Shipped weights (``*.safetensors`` with their provenance in the file's metadata): the landmark network
(``compact-v2``, the default, and ``compact-v1``, the same run at an earlier step), the scale predictor (``scale-v2``, the default, and ``scale-v1``)
and the image adapters (``adapter-v3``, the default, and ``adapter-v2``, both on compact-v2; ``adapter-v1`` on compact-v1), each with its training log and validation curve (``*.csv``).

See :data:`omnifit_model.infer.CHECKPOINTS` and :data:`~omnifit_model.infer.SCALE_CHECKPOINTS` for the names and ``docs/model_card.md`` for how each was trained.
"""
