"""HMC-Policy, its baselines, two-stage training and rollouts (the only package that
imports torch).

Names are imported on first use, so the command line (`hmc_app.policy.cli`) and the
configuration (`hmc_app.policy.config`) load without torch and `hmc --help` stays fast."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__all__ = ["HMCPolicy", "HMCPolicyConfig", "STAGES"]

if TYPE_CHECKING:
    from hmc_app.policy.config import HMCPolicyConfig
    from hmc_app.policy.config import STAGES
    from hmc_app.policy.hmc_policy import HMCPolicy

_WHERE = {"HMCPolicy": "hmc_policy", "STAGES": "config", "HMCPolicyConfig": "config"}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.policy.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.policy' has no attribute {name!r}")
