"""The dataset format and its reader: `load_dataset` opens what `build_dataset`
(``hmc data build``, `hmc_app.dataset.build`) writes.

Sampling
--------
An episode (an MCAP file of `hmc_app.record`) is sampled at the policy rate `rate_hz`
(default 25 Hz) on a grid that starts at the first operator command (ticks before it have
no action) and runs to the last recorded tick: sample k is the control tick at or before
``t_cmd0 + k / rate_hz``, and every on-change channel (operator command, profiles,
whole-body command) is read there by zero-order hold, exactly what the controller was
applying at that tick. The image is the latest head-camera frame at or before that tick
(``image_valid`` is False where none exists yet).

Per sample (N samples in all, A = `ACTION_LAYOUT.size` = 186, P = 53):

====================  ================  ====================================================
array                 dtype, shape      meaning
====================  ================  ====================================================
image                 uint8 (N,S,S,3)   head camera, whole frame resized to S x S (bilinear,
                                        aspect not kept), RGB
image_valid           bool (N,)         a frame exists at or before the sample
proprio               float32 (N,P)     `PROPRIO_LAYOUT`: q, dq, imu_quat, imu_gyro,
                                        estimated palm wrenches (left, right)
action                float32 (N,A)     the unified action (`hmc_app.dataset.action_layout`);
                                        zero wherever the mask is 0
action_mask           bool (N,A)        which entries apply at this step
modality              int64 (N,)        the operator's modality id (index into EXPERTS)
router_target         float32 (N,4)     low-pass filtered one-hot of the modality (below)
router_valid          bool (N,)         False on position-only episodes
whole_body            float32 (N,7)     vx, vy, yaw_rate, base_height, waist r/p/y (also
                                        the action's `whole_body` field)
time                  float64 (N,)      robot time of the sample's tick [s]
episode_index         int32 (N,)        index into meta.json's `episodes`
frame_index           int32 (N,)        sample index within its episode
position_only         bool (N,)         the sample's episode was built as position-only
phase                 int16 (N,)        the scripted phase in force at the sample: an index
                                        into its episode's ``phases`` in meta.json; -1 before
                                        the first phase event and in recordings without
                                        phases (teleoperation, policy rollouts)
====================  ================  ====================================================

Masks. Shared targets (palm pose, joint targets) and the whole-body command always apply.
An expert's profile fields apply at a step when that expert's commanded blend weight is
above zero or it is the operator's modality; otherwise they are zero and masked out (the
paper's zero-padding). The commanded weights apply except on position-only episodes.

Router target. The one-hot of the per-tick modality (``/control/status.modality``) is
run forward through a first-order low-pass filter at the control rate, from the first
command on:

    g_0 = onehot(m_0),   g_i = g_{i-1} + (1 - exp(-(t_i - t_{i-1}) / tau)) (onehot(m_i) - g_{i-1})

with tau = `router_tau` (default 0.2 s), then sampled at the sample ticks. Each g_i is a
convex combination of one-hots, so it lies on the simplex; after a switch it converges to
the new modality with time constant tau (95 % after 3 tau). tau = 0 gives the one-hot.

Position-only (``position_only=True``, ``hmc data build --position-only``): for the
paper's pretraining stage. Every episode of the build is marked ``position_only`` (per
episode in meta.json and per sample); the fields of the joint-impedance, Cartesian and
hybrid experts and the commanded weights are zeroed and masked out at every step (the
position expert's gains, the shared targets and the whole-body command stay); the
router target is the position one-hot with ``router_valid`` False (stage 1 trains no
router). The recorded modality is kept as it was. Episodes in which another expert did
apply still build; meta.json counts those samples (``non_position_samples``) so a
pretraining set that is not really position-only is visible.

Action chunks are not stored: `HmcDataset.__getitem__` slices the next K actions from
``action`` (K = meta ``chunk_size`` unless the loader overrides it), padded with zeros at
the episode end, with ``action_chunk_valid`` (K,) saying which are real (and the router
targets and whole-body commands of the same steps).

On disk
-------
A directory with one ``<array>.npy`` per array above (plain NumPy format, opened with
``np.load(mmap_mode='r')``) and ``meta.json``: ``format`` ("hmc-dataset"),
``schema_version``, build settings (rate_hz, image_size, chunk_size, router_filter,
position_only, recover), ``palm_wrench_solve`` (the recordings' one solve, "arm" or
"joint") and ``observer_gain`` (their one momentum-observer gain K_o [1/s]), ``arrays`` (dtype, shape, description), ``experts``,
``action_layout`` (name, group, shape, offset, size, unit, source per field),
``proprio_layout``, ``episodes`` (file, task, variation, seed, success, stages,
closed_cleanly, position_only, recording_schema_version, phases (the script's phase
names, empty without), start/end sample offsets, ...),
``skipped`` (episodes without a command) and ``stats``. Stats are per array and per field (``mean``, ``std``
(population), ``min``, ``max``, ``count``, lists of the field's flat size), over valid
entries only: action entries where the mask is 1, router targets where ``router_valid``,
images (per channel, in [0, 1]) where ``image_valid``. A field entry with count 0 has mean
0, std 1, min 0, max 0; std can be 0 for constant entries: clamp it before dividing.

The build writes into a fresh ``<out>.tmp-*`` directory beside the output and renames it
into place only when complete (meta.json is the last file written), so a failed or
interrupted build leaves no dataset behind.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS, WHOLE_BODY_FIELDS, ActionLayout
from hmc_app.errors import ConfigError, DatasetError

__all__ = [
    "DATASET_FORMAT",
    "DATASET_SCHEMA_VERSION",
    "PROPRIO_LAYOUT",
    "PROPRIO_SIZE",
    "ARRAYS",
    "HmcDataset",
    "load_dataset",
    "is_dataset",
    "proprio_slices",
]

DATASET_FORMAT = "hmc-dataset"
#: Goes up whenever the on-disk layout or the action layout changes incompatibly.
DATASET_SCHEMA_VERSION = 1

#: The proprioception vector: (name, size, unit, source).
PROPRIO_LAYOUT: tuple[tuple[str, int, str, str], ...] = (
    ("q", 17, "rad", "/robot/state.q"),
    ("dq", 17, "rad/s", "/robot/state.dq"),
    ("imu_quat", 4, "-", "/robot/state.imu_quat (w, x, y, z)"),
    ("imu_gyro", 3, "rad/s", "/robot/state.imu_gyro (pelvis frame)"),
    ("palm_wrench_left", 6, "N | N m", "/control/palm_wrench_estimate.left (sensorless estimate, pelvis axes)"),
    ("palm_wrench_right", 6, "N | N m", "/control/palm_wrench_estimate.right"),
)
PROPRIO_SIZE = sum(s for _, s, _, _ in PROPRIO_LAYOUT)

#: array name -> (dtype, per-sample shape (None: depends on settings), description).
ARRAYS: dict[str, tuple[str, Any, str]] = {
    "image": ("uint8", None, "head camera RGB, resized to image_size x image_size"),
    "image_valid": ("bool", (), "a head-camera frame exists at or before the sample"),
    "proprio": ("float32", (PROPRIO_SIZE,), "proprioception, proprio_layout order"),
    "action": ("float32", (ACTION_LAYOUT.size,), "unified action, action_layout order; 0 where masked"),
    "action_mask": ("bool", (ACTION_LAYOUT.size,), "entries of the action that apply at the step"),
    "modality": ("int64", (), "the operator's modality id (index into experts)"),
    "router_target": ("float32", (len(EXPERTS),), "low-pass filtered modality one-hot (router_filter)"),
    "router_valid": ("bool", (), "the router target is a training target (False on position-only episodes)"),
    "whole_body": ("float32", (len(WHOLE_BODY_FIELDS),), "whole-body command: " + ", ".join(WHOLE_BODY_FIELDS)),
    "time": ("float64", (), "robot time of the sample's control tick [s]"),
    "episode_index": ("int32", (), "index into episodes"),
    "frame_index": ("int32", (), "sample index within its episode"),
    "position_only": ("bool", (), "the sample's episode was built as position-only"),
    "phase": ("int16", (), "scripted phase in force: index into the episode's phases; -1 unknown"),
}


def proprio_slices() -> dict[str, slice]:
    """Where each `PROPRIO_LAYOUT` entry lies in the proprioception vector."""
    out, o = {}, 0
    for name, size, _, _ in PROPRIO_LAYOUT:
        out[name] = slice(o, o + size)
        o += size
    return out


def is_dataset(path: str | Path) -> bool:
    """True if `path` is a directory holding an hmc dataset's meta.json."""
    meta = Path(path) / "meta.json"
    if not meta.is_file():
        return False
    try:
        return json.loads(meta.read_text()).get("format") == DATASET_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


class HmcDataset:
    """A built dataset, memory-mapped (numpy only).

    `len(ds)` samples; `ds[i]` a dict of per-sample arrays (every array of the module
    docstring, plus ``action_chunk`` (K, A), ``action_chunk_mask`` (K, A) and
    ``action_chunk_valid`` (K,): the actions of samples i..i+K-1 of the same episode,
    zero-padded past its end; ``router_target_chunk`` (K, 4) and ``whole_body_chunk``
    (K, 7) likewise, for policies that predict a router belief / WBC command per chunk
    step); `arrays` the memory-mapped arrays by name; `episodes` the
    episode index (dicts with start/end offsets); `stats` the normalization statistics;
    `layout` the `ActionLayout`; `meta` the whole meta.json. `chunk` overrides the stored
    chunk length."""

    def __init__(self, path: str | Path, *, chunk: int | None = None) -> None:
        self.path = Path(path)
        meta_path = self.path / "meta.json"
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: no such dataset directory")
        if not meta_path.is_file():
            raise DatasetError(f"{self.path}: not an hmc dataset (no meta.json)")
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{meta_path}: unreadable ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != DATASET_FORMAT:
            raise DatasetError(f"{self.path}: not an hmc dataset (meta.json format is not {DATASET_FORMAT!r})")
        if meta.get("schema_version") != DATASET_SCHEMA_VERSION:
            raise DatasetError(
                f"{self.path}: dataset schema version {meta.get('schema_version')!r}, this hmc_app "
                f"reads version {DATASET_SCHEMA_VERSION}; rebuild it with `hmc data build`"
            )
        self.meta = meta
        self.layout = ActionLayout.from_json(meta["action_layout"])
        self.episodes: list[dict[str, Any]] = meta["episodes"]
        self.stats: dict[str, Any] = meta["stats"]
        self.chunk = int(meta["chunk_size"] if chunk is None else chunk)
        if self.chunk < 1:
            raise ConfigError(f"chunk must be >= 1, got {self.chunk}")
        self.arrays: dict[str, np.ndarray] = {}
        n = meta["num_samples"]
        for name, info in meta["arrays"].items():
            f = self.path / f"{name}.npy"
            try:
                arr = np.load(f, mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise DatasetError(f"{f}: cannot be read ({exc})") from None
            if list(arr.shape) != info["shape"] or arr.shape[0] != n:
                raise DatasetError(f"{f}: shape {arr.shape} disagrees with meta.json {tuple(info['shape'])}")
            self.arrays[name] = arr
        self._ends = np.array([e["end"] for e in self.episodes], dtype=np.int64)

    def __len__(self) -> int:
        return int(self.meta["num_samples"])

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} out of range for a dataset of {n}")
        out = {name: np.asarray(arr[i]) for name, arr in self.arrays.items()}
        end = int(self._ends[int(out["episode_index"])])
        k = self.chunk
        stop = min(i + k, end)
        chunk = np.zeros((k, self.layout.size), dtype=np.float32)
        cmask = np.zeros((k, self.layout.size), dtype=bool)
        chunk[: stop - i] = self.arrays["action"][i:stop]
        cmask[: stop - i] = self.arrays["action_mask"][i:stop]
        valid = np.zeros(k, dtype=bool)
        valid[: stop - i] = True
        out["action_chunk"] = chunk
        out["action_chunk_mask"] = cmask
        out["action_chunk_valid"] = valid
        for name in ("router_target", "whole_body"):
            arr = self.arrays[name]
            c = np.zeros((k,) + arr.shape[1:], dtype=arr.dtype)
            c[: stop - i] = arr[i:stop]
            out[f"{name}_chunk"] = c
        return out

    def episode_slice(self, e: int) -> slice:
        """Sample indices of episode `e`."""
        ep = self.episodes[e]
        return slice(ep["start"], ep["end"])

    def stats_vector(self, array: str) -> dict[str, np.ndarray]:
        """Stats of `array` ('action' or 'proprio') as full-length vectors (mean, std, min,
        max, count), in layout order, for normalizing whole vectors at once."""
        per = self.stats[array]
        names = self.layout.names if array == "action" else [p["name"] for p in self.meta["proprio_layout"]]
        return {
            k: np.concatenate([np.asarray(per[nm][k], dtype=float) for nm in names])
            for k in ("mean", "std", "min", "max", "count")
        }

    def __repr__(self) -> str:
        return f"HmcDataset({str(self.path)!r}, {len(self)} samples, {len(self.episodes)} episodes)"


def load_dataset(path: str | Path, *, chunk: int | None = None) -> HmcDataset:
    """Open a dataset built by `build_dataset` (memory-mapped; nothing is read up front)."""
    return HmcDataset(path, chunk=chunk)
