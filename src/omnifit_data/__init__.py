"""OmniFit data: the body model and everything made from it (synthesis, shards, pipeline)."""

from omnifit_data import numerics  # noqa: F401  (MKL_CBWR before torch loads: layout-independent sums)

__version__ = "0.1.0"
