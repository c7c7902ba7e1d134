"""Checkpoints: safetensors weights plus JSON, so loading never unpickles code.

A checkpoint is a directory:

    config.json            HMCPolicyConfig
    model.safetensors      weights and buffers (normalisation statistics included)
    meta.json              free-form facts (stage, step, dataset, variant, metrics)
    train_state.safetensors / train_state.json   optimizer state for resuming (optional)

It is written into `<dir>.tmp` and renamed into place, so an interrupted save never leaves
a half-written checkpoint under the real name.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from hmc_app.errors import HmcError
from hmc_app.policy.config import HMCPolicyConfig
from hmc_app.policy.hmc_policy import HMCPolicy

__all__ = ["CheckpointError", "save_checkpoint", "load_policy", "load_train_state", "read_meta", "read_config"]


class CheckpointError(HmcError):
    """A checkpoint directory is missing, incomplete or does not fit the model."""


def save_checkpoint(
    path: str | Path, model: HMCPolicy, *, meta: dict | None = None, optimizer: torch.optim.Optimizer | None = None
) -> Path:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    (tmp / "config.json").write_text(model.config.to_json())
    state = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    save_file(state, str(tmp / "model.safetensors"))
    (tmp / "meta.json").write_text(json.dumps(meta or {}, indent=1, default=float))
    if optimizer is not None:
        sd = optimizer.state_dict()
        tensors, scalars = {}, {}
        for idx, st in sd["state"].items():
            for key, value in st.items():
                if torch.is_tensor(value):
                    tensors[f"{idx}.{key}"] = value.detach().contiguous().clone()
                else:
                    scalars[f"{idx}.{key}"] = value
        save_file(tensors, str(tmp / "train_state.safetensors"))
        (tmp / "train_state.json").write_text(json.dumps({"param_groups": sd["param_groups"], "scalars": scalars}))
    if path.exists():
        shutil.rmtree(path)
    tmp.rename(path)
    return path


def _require(path: Path, name: str) -> Path:
    f = path / name
    if not f.is_file():
        raise CheckpointError(f"{path}: not a checkpoint (no {name})")
    return f


def read_meta(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(_require(path, "meta.json").read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}/meta.json is not valid JSON: {exc.msg}") from None


def read_config(path: str | Path) -> HMCPolicyConfig:
    """The model configuration stored at `path`, without loading the weights."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"{path}: no such checkpoint directory")
    return HMCPolicyConfig.from_json(_require(path, "config.json").read_text())


def load_policy(path: str | Path, *, router: str | None = None) -> HMCPolicy:
    """The policy stored at `path` (eval mode); `router` overrides the routing mode."""
    path = Path(path)
    config = read_config(path)
    if router is not None:
        config = config.replace(router=router)
    model = HMCPolicy(config)
    try:
        state = load_file(str(_require(path, "model.safetensors")))
        # Checkpoints from before `action_stats_valid` existed gave entries without data mean 0
        # and std exactly 1 (a floored or measured std is never exactly 1 in practice).
        if "action_stats_valid" not in state and "action_mean" in state and "action_std" in state:
            state["action_stats_valid"] = (~((state["action_mean"] == 0) & (state["action_std"] == 1))).float()
        model.load_state_dict(state, strict=True)
    except Exception as exc:  # safetensors raises its own error type for a corrupt file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: weights do not fit the model ({first})") from None
    return model.eval()


def load_train_state(path: str | Path, optimizer: torch.optim.Optimizer) -> bool:
    """Restore the optimizer from `path` if it holds a train state; True if it did."""
    path = Path(path)
    if not (path / "train_state.json").is_file():
        return False
    info = json.loads((path / "train_state.json").read_text())
    tensors = load_file(str(path / "train_state.safetensors"))
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = value
    for key, value in info["scalars"].items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": info["param_groups"]})
    return True
