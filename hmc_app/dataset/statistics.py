"""Normalization statistics of a dataset: streaming per-entry moments over the valid
entries (masked actions, valid router targets, valid images), merged episode by episode."""

from __future__ import annotations

from typing import Any

import numpy as np

from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS, WHOLE_BODY_FIELDS
from hmc_app.dataset.dataset import PROPRIO_SIZE, proprio_slices

__all__ = ["Moments", "ImageMoments", "DatasetStats"]


class Moments:
    """Streaming count / mean / M2 / min / max per entry (Chan et al.'s parallel merge)."""

    def __init__(self, size: int) -> None:
        self.count = np.zeros(size)
        self.mean = np.zeros(size)
        self.m2 = np.zeros(size)
        self.min = np.full(size, np.inf)
        self.max = np.full(size, -np.inf)

    def add(self, x: np.ndarray, valid: np.ndarray | None = None) -> None:
        """x (n, size); valid (n, size) or (n,) bool, or None for all."""
        x = np.asarray(x, dtype=np.float64)
        if valid is None:
            valid = np.ones(x.shape, dtype=bool)
        elif valid.ndim == 1:
            valid = np.broadcast_to(valid[:, None], x.shape)
        n_b = valid.sum(axis=0).astype(float)
        xv = np.where(valid, x, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_b = np.where(n_b > 0, xv.sum(axis=0) / np.maximum(n_b, 1), 0.0)
        m2_b = np.where(valid, (x - mean_b) ** 2, 0.0).sum(axis=0)
        n_a = self.count
        n = n_a + n_b
        delta = mean_b - self.mean
        safe = np.maximum(n, 1)
        self.mean = np.where(n > 0, self.mean + delta * n_b / safe, 0.0)
        self.m2 = self.m2 + m2_b + delta**2 * n_a * n_b / safe
        self.count = n
        self.min = np.minimum(self.min, np.where(valid, x, np.inf).min(axis=0, initial=np.inf))
        self.max = np.maximum(self.max, np.where(valid, x, -np.inf).max(axis=0, initial=-np.inf))

    def result(self, sl: slice = slice(None)) -> dict[str, list]:
        c = self.count[sl]
        has = c > 0
        std = np.where(has, np.sqrt(np.maximum(self.m2[sl], 0.0) / np.maximum(c, 1)), 1.0)
        return {
            "mean": np.where(has, self.mean[sl], 0.0).tolist(),
            "std": std.tolist(),
            "min": np.where(has, self.min[sl], 0.0).tolist(),
            "max": np.where(has, self.max[sl], 0.0).tolist(),
            "count": c.astype(int).tolist(),
        }


class ImageMoments:
    """Per-channel pixel statistics in [0, 1], exact: from each channel's histogram of the
    256 pixel values (sum = sum_v n_v v, sum of squares = sum_v n_v v^2)."""

    def __init__(self) -> None:
        self.count = 0
        self.hist = np.zeros((3, 256), dtype=np.int64)

    def add(self, images: np.ndarray) -> None:
        px = np.ascontiguousarray(images, dtype=np.uint8).reshape(-1, 3)
        self.count += len(px)
        for c in range(3):
            self.hist[c] += np.bincount(px[:, c], minlength=256)

    @property
    def sum(self) -> np.ndarray:
        return self.hist @ np.arange(256, dtype=np.int64)

    @property
    def sumsq(self) -> np.ndarray:
        return self.hist @ np.arange(256, dtype=np.int64) ** 2

    @property
    def min(self) -> np.ndarray:
        return np.array([np.flatnonzero(h)[0] if h.any() else 255 for h in self.hist])

    @property
    def max(self) -> np.ndarray:
        return np.array([np.flatnonzero(h)[-1] if h.any() else 0 for h in self.hist])

    def quantile(self, q: float) -> np.ndarray:
        """Per channel, the q-quantile of the pixel values (0-255) with numpy's default
        ("linear") rule over all pixels: sorted values x_0 <= ... <= x_{n-1}, position
        h = (n - 1) q, x_floor(h) + (h - floor(h)) (x_floor(h)+1 - x_floor(h)); the value
        of sorted index i is the first v whose cumulative count exceeds i."""
        if self.count == 0:
            return np.zeros(3)
        h = (self.count - 1) * float(q)
        i0 = int(np.floor(h))
        i1 = min(i0 + 1, self.count - 1)
        cum = np.cumsum(self.hist, axis=1)
        out = np.empty(3)
        for c in range(3):
            v0, v1 = np.searchsorted(cum[c], [i0, i1], side="right")
            out[c] = v0 + (h - i0) * (v1 - v0)
        return out

    def result(self) -> dict[str, list]:
        if self.count == 0:
            return {"mean": [0.0] * 3, "std": [1.0] * 3, "min": [0.0] * 3, "max": [0.0] * 3, "count": [0] * 3}
        mean = self.sum / self.count
        var = np.maximum(self.sumsq / self.count - mean**2, 0.0)
        return {
            "mean": (mean / 255).tolist(),
            "std": (np.sqrt(var) / 255).tolist(),
            "min": (self.min / 255).tolist(),
            "max": (self.max / 255).tolist(),
            "count": [self.count] * 3,
        }


class DatasetStats:
    """The normalization statistics of a dataset, accumulated episode by episode."""

    def __init__(self) -> None:
        self.action = Moments(ACTION_LAYOUT.size)
        self.proprio = Moments(PROPRIO_SIZE)
        self.whole_body = Moments(len(WHOLE_BODY_FIELDS))
        self.router = Moments(len(EXPERTS))
        self.image = ImageMoments()

    def add(self, a: dict[str, np.ndarray]) -> None:
        self.action.add(a["action"], a["action_mask"])
        self.proprio.add(a["proprio"])
        self.whole_body.add(a["whole_body"])
        self.router.add(a["router_target"], a["router_valid"])
        self.image.add(a["image"][a["image_valid"]])

    def to_json(self) -> dict[str, Any]:
        return {
            "action": {f.name: self.action.result(f.slice) for f in ACTION_LAYOUT},
            "proprio": {name: self.proprio.result(sl) for name, sl in proprio_slices().items()},
            "whole_body": self.whole_body.result(),
            "router_target": self.router.result(),
            "image": self.image.result(),
        }
