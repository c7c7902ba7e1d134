"""HMC-Policy, its baselines, two-stage training and rollouts (the only package that
imports torch)."""

from hmc_app.policy.config import HMCPolicyConfig
from hmc_app.policy.hmc_policy import STAGES, HMCPolicy

__all__ = ["HMCPolicy", "HMCPolicyConfig", "STAGES"]
