"""Training samples from episode recordings: `build_dataset` (``hmc data build``) and
`load_dataset`.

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
action                float32 (N,A)     the unified action (`hmc_app.data.action_layout`);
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
position_only, recover), ``arrays`` (dtype, shape, description), ``experts``,
``action_layout`` (name, group, shape, offset, size, unit, source per field),
``proprio_layout``, ``episodes`` (file, task, variation, seed, success, stages,
closed_cleanly, position_only, recording_schema_version, start/end sample offsets, ...),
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

import datetime as _dt
import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.data.action_layout import ACTION_LAYOUT, EXPERTS, WHOLE_BODY_FIELDS, ActionLayout, rotation_to_6d
from hmc_app.data.output_folder import check_out, move_into_place, staging_folder
from hmc_app.errors import ConfigError, HmcError

__all__ = [
    "DATASET_FORMAT",
    "DATASET_SCHEMA_VERSION",
    "PROPRIO_LAYOUT",
    "ARRAYS",
    "DatasetError",
    "HmcDataset",
    "build_dataset",
    "load_dataset",
    "is_dataset",
    "collect_recordings",
    "router_target",
    "resize_image",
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
}

_EPS = 1e-9  # [s] tolerance when matching sample times to tick times


class DatasetError(HmcError):
    """A dataset cannot be built or loaded; the message names the path and the problem."""


# -- inputs ------------------------------------------------------------------------------------
def collect_recordings(paths: Sequence[str | Path]) -> list[Path]:
    """The episode files named by `paths`: files as given, directories expanded to their
    ``*.mcap`` files (sorted, not recursive). Raises `DatasetError` for an empty list, a
    missing path, a directory without recordings, or a file named twice."""
    if not paths:
        raise DatasetError("no recordings given: name one or more MCAP files or folders of them")
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.mcap") if q.is_file())
            if not found:
                raise DatasetError(f"{p}: folder holds no .mcap recordings")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise DatasetError(f"{p}: no such file or folder")
    seen: dict[Path, Path] = {}
    for p in out:
        key = p.resolve()
        if key in seen:
            raise DatasetError(f"{p}: recording given twice (would duplicate its samples)")
        seen[key] = p
    return out


def _check_inputs(files: list[Path], recover: bool) -> None:
    """Fail on the first unusable file before any building starts."""
    from hmc_app.record import check_recording

    for p in files:
        report = check_recording(p)  # RecordingError (an HmcError) for missing / not MCAP / foreign files
        if not report.closed_cleanly and not recover:
            raise DatasetError(f"{p}: the recording was not closed cleanly ({report.problem or 'no result record'}); "
                               f"pass --recover (recover=True) to use its {report.chunks} complete chunks, "
                               f"or leave it out")


def is_dataset(path: str | Path) -> bool:
    """True if `path` is a directory holding an hmc dataset's meta.json."""
    meta = Path(path) / "meta.json"
    if not meta.is_file():
        return False
    try:
        return json.loads(meta.read_text()).get("format") == DATASET_FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def _check_out(out: Path, overwrite: bool) -> None:
    check_out(out, overwrite, holds=is_dataset, kind="a dataset", other="an hmc dataset")


# -- per episode ---------------------------------------------------------------------------------
def router_target(times: np.ndarray, modality: np.ndarray, tau: float, n_experts: int = len(EXPERTS)) -> np.ndarray:
    """The router's training target per tick: onehot(modality) through a first-order
    low-pass filter with time constant `tau` [s], run forward from the first tick (which
    starts at its own one-hot). times (T,) [s], modality (T,) ids -> (T, n_experts)."""
    times = np.asarray(times, dtype=float)
    modality = np.asarray(modality, dtype=int)
    onehot = np.zeros((len(modality), n_experts))
    onehot[np.arange(len(modality)), modality] = 1.0
    if tau <= 0 or len(modality) == 0:
        return onehot
    alpha = 1.0 - np.exp(-np.diff(times) / tau)
    out = np.empty_like(onehot)
    g = onehot[0].copy()
    out[0] = g
    for i in range(1, len(modality)):
        g += alpha[i - 1] * (onehot[i] - g)
        out[i] = g
    return out


@dataclass
class _Settings:
    rate: float
    image_size: int
    chunk: int
    position_only: bool
    recover: bool
    router_tau: float
    successful_only: bool = False


def resize_image(img: np.ndarray, size: int) -> np.ndarray:
    """An (H, W, 3) uint8 image resized to (size, size, 3), bilinear (the policy's input;
    rollouts use the same function so training and acting see the same pixels)."""
    from PIL import Image

    if img.shape[0] == size and img.shape[1] == size:
        return img
    return np.asarray(Image.fromarray(img).resize((size, size), Image.BILINEAR))


def _episode_samples(ep, s: _Settings) -> dict[str, np.ndarray] | None:
    """Arrays of one episode (None: no operator command, nothing to learn from)."""
    t_state = np.asarray(ep.state.time, dtype=float)
    if len(ep.command) == 0 or len(t_state) == 0:
        return None
    t0 = float(ep.command.time[0])
    t_end = float(t_state[-1])
    if t_end + _EPS < t0:
        return None
    n = int(math.floor((t_end - t0) * s.rate + 1e-6)) + 1
    grid = t0 + np.arange(n) / s.rate
    tick = np.clip(np.searchsorted(t_state, grid + _EPS, side="right") - 1, 0, None)
    ts = t_state[tick]

    cmd = ep.command.at(ts)
    prof = ep.profiles.at(ts)
    wb = ep.whole_body.at(ts)
    modality = np.asarray(cmd["modality"], dtype=np.int64)
    weights = np.asarray(cmd["weights"], dtype=float)

    L = ACTION_LAYOUT
    # The palm pose targets: /operator/palm_targets (foxglove.PosesInFrame) in recordings of
    # schema version 2, /operator/command in version 1; read_episode gives both alike.
    values = {
        "palm_position": cmd["palm_position"],
        "palm_rotation_6d": rotation_to_6d(cmd["palm_rotation"]),
        "q_d": cmd["q_d"],
        "position.kp": prof["position.kp"],
        "position.kd": prof["position.kd"],
        "joint_impedance.stiffness": prof["joint_impedance.stiffness"],
        "joint_impedance.damping": prof["joint_impedance.damping"],
        "cartesian_impedance.stiffness": prof["cartesian_impedance.stiffness"],
        "cartesian_impedance.damping": prof["cartesian_impedance.damping"],
        "hybrid.task_frame_6d": rotation_to_6d(prof["hybrid.task_frame"]),
        "hybrid.force_selection": prof["hybrid.force_selection"],
        "hybrid.force": prof["hybrid.force"],
        "hybrid.stiffness": prof["hybrid.stiffness"],
        "hybrid.damping": prof["hybrid.damping"],
        "weights": weights,
        "whole_body": np.stack([np.asarray(wb[k], dtype=float) for k in WHOLE_BODY_FIELDS], axis=-1),
    }
    action = L.join(values, batch_shape=(n,))
    onehot = np.zeros((n, len(EXPERTS)), dtype=bool)
    onehot[np.arange(n), modality] = True
    applies = (weights > 0) | onehot
    non_position = int(applies[:, 1:].any(axis=1).sum())
    if s.position_only:
        applies = np.zeros_like(applies)
        applies[:, 0] = True
    mask = L.mask(applies, router=not s.position_only)
    action *= mask

    # Router target at the control rate, from the first command's tick on.
    first = int(np.searchsorted(t_state, t0 - _EPS, side="left"))
    if s.position_only:
        target = np.zeros((n, len(EXPERTS)))
        target[:, 0] = 1.0
    else:
        tick_modality = np.asarray(ep.status.modality, dtype=np.int64)[first:]
        tick_modality = np.where(tick_modality < 0, modality[0], tick_modality)
        target = router_target(t_state[first:], tick_modality, s.router_tau)[tick - first]

    st = ep.state
    idx = tick
    proprio = np.concatenate([
        np.asarray(st.q, dtype=float)[idx], np.asarray(st.dq, dtype=float)[idx],
        np.asarray(st.imu_quat, dtype=float)[idx], np.asarray(st.imu_gyro, dtype=float)[idx],
        np.asarray(ep.wrench_estimate.left, dtype=float)[idx], np.asarray(ep.wrench_estimate.right, dtype=float)[idx],
    ], axis=1)
    if proprio.shape[1] != PROPRIO_SIZE:
        raise DatasetError(f"{ep.path}: proprioception has {proprio.shape[1]} entries, expected {PROPRIO_SIZE} "
                           "(a robot with another joint count?)")

    images = np.zeros((n, s.image_size, s.image_size, 3), dtype=np.uint8)
    img_times = np.asarray(ep.images.times, dtype=float)
    img_idx = np.searchsorted(img_times, ts + _EPS, side="right") - 1 if len(img_times) else np.full(n, -1)
    image_valid = img_idx >= 0
    cache: dict[int, np.ndarray] = {}
    for k in np.flatnonzero(image_valid):
        j = int(img_idx[k])
        if j not in cache:
            cache.clear()  # indices only go up
            cache[j] = resize_image(ep.images[j], s.image_size)
        images[k] = cache[j]

    return {
        "image": images,
        "image_valid": image_valid,
        "proprio": proprio.astype(np.float32),
        "action": action.astype(np.float32),
        "action_mask": mask.astype(bool),
        "modality": modality,
        "router_target": target.astype(np.float32),
        "router_valid": np.full(n, not s.position_only),
        "whole_body": values["whole_body"].astype(np.float32),
        "time": ts.astype(np.float64),
        "frame_index": np.arange(n, dtype=np.int32),
        "position_only": np.full(n, s.position_only),
        "_non_position": np.array(non_position),
    }


# -- statistics ----------------------------------------------------------------------------------
class _Moments:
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
        self.m2 = self.m2 + m2_b + delta ** 2 * n_a * n_b / safe
        self.count = n
        self.min = np.minimum(self.min, np.where(valid, x, np.inf).min(axis=0, initial=np.inf))
        self.max = np.maximum(self.max, np.where(valid, x, -np.inf).max(axis=0, initial=-np.inf))

    def result(self, sl: slice = slice(None)) -> dict[str, list]:
        c = self.count[sl]
        has = c > 0
        std = np.where(has, np.sqrt(np.maximum(self.m2[sl], 0.0) / np.maximum(c, 1)), 1.0)
        return {"mean": np.where(has, self.mean[sl], 0.0).tolist(), "std": std.tolist(),
                "min": np.where(has, self.min[sl], 0.0).tolist(), "max": np.where(has, self.max[sl], 0.0).tolist(),
                "count": c.astype(int).tolist()}


def _proprio_slices() -> dict[str, slice]:
    out, o = {}, 0
    for name, size, _, _ in PROPRIO_LAYOUT:
        out[name] = slice(o, o + size)
        o += size
    return out


class _ImageMoments:
    """Per-channel pixel statistics in [0, 1], from exact integer sums (no float copy of the images)."""

    def __init__(self) -> None:
        self.count = 0
        self.sum = np.zeros(3, dtype=np.int64)
        self.sumsq = np.zeros(3, dtype=np.int64)
        self.min = np.full(3, 255)
        self.max = np.zeros(3, dtype=np.int64)

    def add(self, images: np.ndarray) -> None:
        for img in images:  # one image at a time keeps the int64 temporaries small
            px = img.reshape(-1, 3).astype(np.int64)
            self.count += len(px)
            self.sum += px.sum(axis=0)
            self.sumsq += (px * px).sum(axis=0)
            self.min = np.minimum(self.min, px.min(axis=0))
            self.max = np.maximum(self.max, px.max(axis=0))

    def result(self) -> dict[str, list]:
        if self.count == 0:
            return {"mean": [0.0] * 3, "std": [1.0] * 3, "min": [0.0] * 3, "max": [0.0] * 3, "count": [0] * 3}
        mean = self.sum / self.count
        var = np.maximum(self.sumsq / self.count - mean ** 2, 0.0)
        return {"mean": (mean / 255).tolist(), "std": (np.sqrt(var) / 255).tolist(), "min": (self.min / 255).tolist(),
                "max": (self.max / 255).tolist(), "count": [self.count] * 3}


class _Stats:
    def __init__(self) -> None:
        self.action = _Moments(ACTION_LAYOUT.size)
        self.proprio = _Moments(PROPRIO_SIZE)
        self.whole_body = _Moments(len(WHOLE_BODY_FIELDS))
        self.router = _Moments(len(EXPERTS))
        self.image = _ImageMoments()

    def add(self, a: dict[str, np.ndarray]) -> None:
        self.action.add(a["action"], a["action_mask"])
        self.proprio.add(a["proprio"])
        self.whole_body.add(a["whole_body"])
        self.router.add(a["router_target"], a["router_valid"])
        self.image.add(a["image"][a["image_valid"]])

    def to_json(self) -> dict[str, Any]:
        return {
            "action": {f.name: self.action.result(f.slice) for f in ACTION_LAYOUT},
            "proprio": {name: self.proprio.result(sl) for name, sl in _proprio_slices().items()},
            "whole_body": self.whole_body.result(),
            "router_target": self.router.result(),
            "image": self.image.result(),
        }


# -- build -----------------------------------------------------------------------------------
def build_dataset(recordings: Sequence[str | Path], out: str | Path, *, rate: float = 25.0, image_size: int = 96,
                  chunk: int = 16, position_only: bool = False, recover: bool = False, router_tau: float = 0.2,
                  overwrite: bool = False, successful_only: bool = False, workers: int = 1,
                  log: Callable[[str], None] | None = None) -> Path:
    """Build a dataset from episode recordings into the directory `out` (see the module
    docstring for what it holds) and return its path.

    rate: policy rate [Hz] (0 < rate <= the control rate); image_size: side of the stored
    square image [px]; chunk: default action-chunk length K of the loader; position_only:
    build as position-only pretraining data; recover: use the complete chunks of
    recordings that were not closed cleanly (otherwise they are an error); router_tau:
    time constant of the router target's low-pass filter [s]; overwrite: replace an
    existing dataset at `out`; successful_only: skip episodes whose recorded result is not
    a success (listed under ``skipped`` in meta.json); workers: processes reading the
    recordings in parallel (the dataset is the same for any number); log: called with one
    line per episode, in the recordings' order.

    Raises `DatasetError` / `RecordingError` (both `HmcError`) for bad inputs before
    anything is written; a build that fails later leaves nothing at `out`.
    """
    if not (isinstance(rate, (int, float)) and math.isfinite(rate) and 0 < rate <= 500):
        raise ConfigError(f"--rate must be in (0, 500] Hz (the control rate is 500 Hz), got {rate}")
    if not (isinstance(image_size, int) and 8 <= image_size <= 1024):
        raise ConfigError(f"--image-size must be an integer in [8, 1024] px, got {image_size}")
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ConfigError(f"--chunk must be an integer >= 1, got {chunk}")
    if not (math.isfinite(router_tau) and router_tau >= 0):
        raise ConfigError(f"--router-tau must be >= 0 s, got {router_tau}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"--workers must be an integer >= 1, got {workers}")
    files = collect_recordings(recordings)
    out = Path(out)
    _check_out(out, overwrite)
    _check_inputs(files, recover)
    settings = _Settings(float(rate), int(image_size), int(chunk), bool(position_only), bool(recover), float(router_tau),
                         bool(successful_only))
    log = log or (lambda line: None)

    tmp = staging_folder(out)
    try:
        _build_into(tmp, files, settings, log, workers)
        move_into_place(tmp, out, holds=is_dataset)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _read_part(job: tuple[int, Path, _Settings, Path]) -> dict[str, Any]:
    """Read recording `i` and save its arrays as parts/<i>.<name>.npy (one worker's job);
    returns what the builder needs to know of it, or why it is skipped."""
    from hmc_app.record import read_episode

    i, p, s, parts = job
    ep = read_episode(p, recover=s.recover)
    if s.successful_only and not (ep.result or {}).get("success"):
        return {"skipped": "not a successful episode", "log": f"{p}: skipped (not successful)"}
    if len(ep.command) and (len(ep.profiles) == 0 or len(ep.whole_body) == 0):
        raise DatasetError(f"{p}: the recording has operator commands but no "
                           f"{'profiles' if len(ep.profiles) == 0 else 'whole-body'} messages")
    try:
        arrays = _episode_samples(ep, s)
    except KeyError as exc:
        raise DatasetError(f"{p}: the recording lacks a field the dataset needs ({exc.args[0]})") from None
    if arrays is None:
        return {"skipped": "no operator command in the recording", "log": f"{p}: skipped (no operator command)"}
    non_position = int(arrays.pop("_non_position"))
    for name, arr in arrays.items():
        np.save(parts / f"{i:06d}.{name}.npy", arr)
    n = len(arrays["time"])
    counts = np.bincount(arrays["modality"], minlength=len(EXPERTS))
    meta, result = ep.meta, ep.result or {}
    tag = "" if ep.closed_cleanly else " (recovered)"
    return {
        "names": list(arrays), "log": f"{p}: {n} samples, {ep.duration:.2f} s, task {meta.get('task')}, "
                                      f"success {ep.success}{tag}",
        "episode": {
            "file": str(p.resolve()), "name": p.stem,
            "task": meta.get("task"), "variation": meta.get("variation"), "seed": meta.get("seed"),
            "source": meta.get("source"), "operator": meta.get("operator"),
            "robot_sha256": meta.get("robot_sha256"), "software_version": meta.get("software_version"),
            "recording_schema_version": meta.get("schema_version"),
            "success": ep.success, "stages": result.get("stages", {}),
            "closed_cleanly": ep.closed_cleanly, "position_only": s.position_only,
            "length": n, "t_start": float(arrays["time"][0]), "t_end": float(arrays["time"][-1]),
            "duration": ep.duration, "images": int(arrays["image_valid"].sum()),
            "modality_samples": {name: int(c) for name, c in zip(EXPERTS, counts)},
            "non_position_samples": non_position,
        },
    }


def _read_parts(jobs: list, workers: int):
    """`_read_part` of each job, in job order: in this process, or in `workers` processes
    (each recording is independent; reading the MCAP is most of a build's time)."""
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_read_part, jobs)
        return
    from concurrent.futures import ProcessPoolExecutor

    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)))
    try:
        yield from pool.map(_read_part, jobs)
    finally:
        pool.shutdown(cancel_futures=True)


def _build_into(tmp: Path, files: list[Path], s: _Settings, log: Callable[[str], None], workers: int = 1) -> None:
    parts = tmp / "parts"
    parts.mkdir()
    stats = _Stats()
    episodes: list[dict[str, Any]] = []
    part_of: list[int] = []  # the recording index of each episode's parts
    skipped: list[dict[str, str]] = []
    total = 0
    jobs = [(i, p, s, parts) for i, p in enumerate(files)]
    for (i, p, _, _), r in zip(jobs, _read_parts(jobs, workers)):
        log(r["log"])
        if "skipped" in r:
            skipped.append({"file": str(p), "reason": r["skipped"]})
            continue
        e = len(episodes)
        stats.add({name: np.load(parts / f"{i:06d}.{name}.npy", mmap_mode="r") for name in r["names"]})
        n = r["episode"]["length"]
        episodes.append({"index": e, **r["episode"], "start": total, "end": total + n})
        part_of.append(i)
        total += n
    if total == 0:
        raise DatasetError("no samples: none of the recordings holds an operator command")

    shapes: dict[str, tuple[int, ...]] = {}
    for name, (dtype, per, _) in ARRAYS.items():
        per = (s.image_size, s.image_size, 3) if name == "image" else per
        shape = (total,) + tuple(per)
        shapes[name] = shape
        mm = np.lib.format.open_memmap(tmp / f"{name}.npy", mode="w+", dtype=np.dtype(dtype), shape=shape)
        for e, ep_meta in enumerate(episodes):
            if name == "episode_index":  # known without a part of its own
                mm[ep_meta["start"]:ep_meta["end"]] = e
                continue
            part = parts / f"{part_of[e]:06d}.{name}.npy"
            mm[ep_meta["start"]:ep_meta["end"]] = np.load(part, mmap_mode="r")
            part.unlink()
        mm.flush()
        del mm
    shutil.rmtree(parts)

    from hmc_app import __version__

    meta_out = {
        "format": DATASET_FORMAT,
        "schema_version": DATASET_SCHEMA_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "software_version": __version__,
        "rate_hz": s.rate,
        "image_size": s.image_size,
        "chunk_size": s.chunk,
        "position_only": s.position_only,
        "recover": s.recover,
        "router_filter": {
            "kind": "first-order low-pass of the modality one-hot, run forward at the control rate",
            "time_constant_s": s.router_tau,
            "update": "g_i = g_{i-1} + (1 - exp(-(t_i - t_{i-1}) / tau)) * (onehot(m_i) - g_{i-1}), g_0 = onehot(m_0)",
        },
        "num_samples": total,
        "num_episodes": len(episodes),
        "experts": list(EXPERTS),
        "whole_body_fields": list(WHOLE_BODY_FIELDS),
        "arrays": {name: {"dtype": dtype, "shape": list(shapes[name]), "description": desc}
                   for name, (dtype, _, desc) in ARRAYS.items()},
        "action_layout": ACTION_LAYOUT.to_json(),
        "proprio_layout": [{"name": nm, "offset": sl.start, "size": sl.stop - sl.start, "unit": u, "source": src}
                           for (nm, _, u, src), sl in zip(PROPRIO_LAYOUT, _proprio_slices().values())],
        "episodes": episodes,
        "skipped": skipped,
        "stats": stats.to_json(),
    }
    with open(tmp / "meta.json.part", "w") as f:
        json.dump(meta_out, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp / "meta.json.part", tmp / "meta.json")


# -- load ----------------------------------------------------------------------------------------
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
            raise DatasetError(f"{self.path}: dataset schema version {meta.get('schema_version')!r}, this hmc_app "
                               f"reads version {DATASET_SCHEMA_VERSION}; rebuild it with `hmc data build`")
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
        chunk[:stop - i] = self.arrays["action"][i:stop]
        cmask[:stop - i] = self.arrays["action_mask"][i:stop]
        valid = np.zeros(k, dtype=bool)
        valid[:stop - i] = True
        out["action_chunk"] = chunk
        out["action_chunk_mask"] = cmask
        out["action_chunk_valid"] = valid
        for name in ("router_target", "whole_body"):
            arr = self.arrays[name]
            c = np.zeros((k,) + arr.shape[1:], dtype=arr.dtype)
            c[:stop - i] = arr[i:stop]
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
        return {k: np.concatenate([np.asarray(per[nm][k], dtype=float) for nm in names])
                for k in ("mean", "std", "min", "max", "count")}

    def __repr__(self) -> str:
        return f"HmcDataset({str(self.path)!r}, {len(self)} samples, {len(self.episodes)} episodes)"


def load_dataset(path: str | Path, *, chunk: int | None = None) -> HmcDataset:
    """Open a dataset built by `build_dataset` (memory-mapped; nothing is read up front)."""
    return HmcDataset(path, chunk=chunk)

