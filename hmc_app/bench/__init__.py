"""Benchmarks behind `hmc bench ...` (speed is measured here, never in tests)."""
