"""HMC-Policy, its baselines, two-stage training and rollouts (the only package that
imports torch). `hmc_app.policy.train.train` and `hmc_app.policy.evaluate.evaluate` are
reached through their modules (a package attribute would clash with the module's name).

Names are imported on first use, so the command line (`hmc_app.policy.cli`) and the
configuration (`hmc_app.policy.config`) load without torch and `hmc --help` stays fast."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__all__ = [
    "HMCPolicy",
    "HMCPolicyConfig",
    "STAGES",
    "TrainConfig",
    "model_config",
    "load_policy",
    "save_checkpoint",
    "run_rollout",
    "PolicyOperator",
    "parse_variant",
    "write_tables",
]

if TYPE_CHECKING:
    from hmc_app.policy.checkpoint import load_policy, save_checkpoint
    from hmc_app.policy.config import STAGES, HMCPolicyConfig, TrainConfig, model_config
    from hmc_app.policy.evaluate import parse_variant, write_tables
    from hmc_app.policy.hmc_policy import HMCPolicy
    from hmc_app.policy.rollout import PolicyOperator, run_rollout

_WHERE = {
    "HMCPolicy": "hmc_policy",
    "STAGES": "config",
    "HMCPolicyConfig": "config",
    "TrainConfig": "config",
    "model_config": "config",
    "load_policy": "checkpoint",
    "save_checkpoint": "checkpoint",
    "run_rollout": "rollout",
    "PolicyOperator": "rollout",
    "parse_variant": "evaluate",
    "write_tables": "evaluate",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.policy.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.policy' has no attribute {name!r}")
