"""Test support, not the fitting API: seeded random bodies and their landmarks (:mod:`.bodies`) and clouds
of things that are not a person (:mod:`.objects`), shared by the tests and the benchmarks."""
