"""OmniFit evaluation: metrics, benchmark splits, leaderboard and reports.

Above ``omnifit_model`` and ``omnifit_data``, below the commands (docs/architecture.md).
"""

import omnifit_data.numerics  # noqa: F401  (MKL_CBWR before torch loads: layout-independent sums)
