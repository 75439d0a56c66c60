"""OmniFit data: the body model and everything made from it (synthesis, shards, pipeline).

The lowest layer: it imports nothing of the other packages (docs/architecture.md).
"""

from omnifit_data import numerics  # noqa: F401  (MKL_CBWR before torch loads: layout-independent sums)

__version__ = "0.1.0"
