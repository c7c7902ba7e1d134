"""Benchmarks behind `hmc bench ...` (speed is measured here, never in tests): the
simulator (`sim_bench`), the HMC-Controller tick (`control_bench`), the recorder's cost to
the loop (`record_bench`) and the teleoperation page (`teleop_bench`). The policy's
benchmark is `hmc_app.policy.bench`, since only `hmc_app.policy` imports torch."""

__all__ = ["TICKS"]

#: Control ticks per timing block of `hmc bench sim` and `hmc bench control`.
TICKS = 2000
