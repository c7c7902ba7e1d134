"""Checks shared by the controller profiles: each raises `ConfigError` naming the field."""

from __future__ import annotations

import numpy as np

from hmc_app.errors import ConfigError

__all__ = ["as_vector", "non_negative", "unit_rows", "per_joint"]


def as_vector(owner: str, name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """`value` broadcast to `shape` as a finite float array."""
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=float), shape).copy()
    except (ValueError, TypeError):
        raise ConfigError(f"{owner}.{name} must have shape {shape}, got {np.shape(value)}") from None
    if not np.isfinite(arr).all():
        raise ConfigError(f"{owner}.{name} must be finite")
    return arr


def non_negative(owner: str, name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = as_vector(owner, name, value, shape)
    if (arr < 0).any():
        raise ConfigError(f"{owner}.{name} must be non-negative (got {arr.min():g})")
    return arr


def unit_rows(owner: str, name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = as_vector(owner, name, value, shape)
    norms = np.linalg.norm(arr.reshape(-1, shape[-1]), axis=1)
    if np.abs(norms - 1.0).max() > 1e-6:
        raise ConfigError(f"{owner}.{name} must hold unit vectors (norms {np.round(norms, 4).tolist()})")
    return arr


def per_joint(
    owner: str, name: str, values: dict[str, float], joints: tuple[str, ...], default: np.ndarray
) -> np.ndarray:
    """A per-joint array from a {joint name: value} dict over `default`; unknown joints raise."""
    out = np.array(default, dtype=float)
    index = {j: i for i, j in enumerate(joints)}
    for joint, v in values.items():
        if joint not in index:
            raise ConfigError(f"{owner}.{name}: unknown joint {joint!r}")
        out[index[joint]] = v
    return out
