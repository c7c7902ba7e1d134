"""Datasets for training: MCAP recordings to memory-mapped training samples
(`hmc_app.dataset.build`, ``hmc data build``), the format and its reader
(`hmc_app.dataset.dataset`), the unified action layout (`hmc_app.dataset.action_layout`) and
the LeRobot v3.0 export (`hmc_app.dataset.export_lerobot`).

Names are imported on first use, so `hmc_app.dataset.action_layout` (numpy only) loads
neither the recorder nor the simulator."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hmc_app.dataset.action_layout import ACTION_LAYOUT
    from hmc_app.dataset.build import build_dataset, collect_recordings
    from hmc_app.dataset.dataset import DATASET_SCHEMA_VERSION, HmcDataset, is_dataset, load_dataset
    from hmc_app.dataset.episode_samples import resize_image, router_target
    from hmc_app.errors import DatasetError

__all__ = [
    "ACTION_LAYOUT",
    "DATASET_SCHEMA_VERSION",
    "DatasetError",
    "HmcDataset",
    "build_dataset",
    "collect_recordings",
    "is_dataset",
    "load_dataset",
    "router_target",
    "resize_image",
]

_WHERE = {
    "ACTION_LAYOUT": "action_layout",
    "DATASET_SCHEMA_VERSION": "dataset",
    "HmcDataset": "dataset",
    "is_dataset": "dataset",
    "load_dataset": "dataset",
    "build_dataset": "build",
    "collect_recordings": "build",
    "router_target": "episode_samples",
    "resize_image": "episode_samples",
}


def __getattr__(name: str):
    if name == "DatasetError":
        from hmc_app.errors import DatasetError

        return DatasetError
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.dataset.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.dataset' has no attribute {name!r}")
