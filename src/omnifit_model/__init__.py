"""OmniFit model: the compact landmark/scale/image network and SMPL-X fitting.

Above ``omnifit_data``, below the evaluation and the commands (docs/architecture.md).
"""

import omnifit_data.numerics  # noqa: F401  (MKL_CBWR before torch loads: layout-independent sums)
