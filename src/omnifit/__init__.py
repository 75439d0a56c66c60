import omnifit_data.numerics  # noqa: F401  (MKL_CBWR before torch loads: layout-independent sums)
