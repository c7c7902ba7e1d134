"""hmc_app: browser teleoperation, heterogeneous meta-control and policy learning for a
simulated Unitree G1 (after "HMC: Learning Heterogeneous Meta-Control for Contact-Rich
Loco-Manipulation")."""

from hmc_app.errors import HmcError

__version__ = "0.1.0"
__all__ = ["HmcError", "__version__"]
