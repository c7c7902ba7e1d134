"""`hmc data export-lerobot`: an hmc dataset as a LeRobot v3.0 dataset.

The input is a dataset built by `hmc data build` (a directory with ``meta.json``), or
recordings (MCAP files or folders), which are first built with the same options as
``hmc data build`` into a temporary dataset. Either way every LeRobot frame is one sample of
that dataset, in order, with the same values: LeRobot users get exactly what hmc trains on.

Layout (LeRobot ``codebase_version`` "v3.0")::

    OUT/meta/info.json                            fps, features (dtype, shape, names), totals,
                                                  data_path template, chunks_size, files_size
    OUT/meta/stats.json                           per feature: min, max, mean, std, count,
                                                  q01, q10, q50, q90, q99 (over all frames)
    OUT/meta/tasks.parquet                        task (text, the index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet  one row per episode: episode_index, tasks,
                                                  length, dataset_from_index/_to_index,
                                                  data/chunk_index, data/file_index, per-episode
                                                  stats/<feature>/<stat>, hmc/* (name, task,
                                                  variation, seed, success, ...)
    OUT/data/chunk-000/file-000.parquet           one row per frame (a new file past
                                                  data_files_size_in_mb, episodes never split)
    OUT/meta/hmc_dataset.json                     the source dataset's meta.json (layouts,
                                                  masked statistics, episode index, settings)

Frames. ``timestamp`` is ``frame_index / fps`` (float32), as LeRobot's recorder writes it;
the robot time of the sample's control tick is ``hmc.robot_time``. ``index`` is the frame's
index in the whole dataset (= the hmc sample index), ``task_index`` indexes tasks.parquet.

Images. No video encoder is assumed (no ffmpeg on the machines this project targets), so
the head camera is an ``image`` feature: each frame's picture is a PNG inside the parquet
file (a struct of ``bytes`` and ``path``, as Hugging Face ``datasets.Image`` stores it),
lossless, so it decodes to the dataset's ``image`` array exactly. ``video_path`` is null.

Features. LeRobot treats every feature whose key starts with ``observation`` or ``action``
as a policy input or output, so only these three use those prefixes:

==========================  =========  ======  ==================================================
feature                     dtype      shape   content
==========================  =========  ======  ==================================================
observation.images.head     image      S,S,3   head camera (hmc ``image``), PNG
observation.state           float32    53      proprioception (hmc ``proprio``), names from the
                                               proprio layout
action                      float32    n       what a LeRobot policy learns: the command the
                                               controller executed (`policy_action`: shared
                                               targets, blend weights, whole-body command, the
                                               profiles of the experts the dataset uses)
hmc.action_unified          float32    186     the unified action (hmc ``action``), names from
                                               the action layout
hmc.action_mask             bool       186     which unified-action entries apply (hmc
                                               ``action_mask``)
hmc.action.<group>          float32    k       the action's entries of one group: ``shared``,
                                               ``position``, ``joint_impedance``,
                                               ``cartesian_impedance``, ``hybrid``, ``router``
                                               (the per-expert fields; zero where masked)
hmc.expert_applies          bool       4       the expert's fields apply at the step
hmc.modality                int64      1       the operator's modality id (index into experts)
hmc.router_target           float32    4       low-pass filtered modality one-hot
hmc.router_valid            bool       1       the router target is a training target
hmc.whole_body              float32    7       whole-body command (vx, vy, yaw_rate, base_height,
                                               waist roll/pitch/yaw)
hmc.camera_valid            bool       1       a head-camera frame existed (else a black image)
hmc.position_only           bool       1       the episode was built as position-only
hmc.robot_time              float64    1       robot time of the sample's control tick [s]
==========================  =========  ======  ==================================================

plus LeRobot's own timestamp, frame_index, episode_index, index and task_index. Statistics
in stats.json are over all frames (LeRobot's convention; in ``hmc.action_unified`` masked
entries count as zeros, in ``action`` they hold their field's mean where it applies); an
entry constant over the frames has its std written as 1, so LeRobot's mean/std
normalisation of every feature is finite. hmc's statistics over valid entries only are in
meta/hmc_dataset.json.

The export writes into a fresh ``<out>.tmp-*`` directory beside OUT and renames it into
place only when complete, so a failed export leaves nothing behind; an existing export is
replaced only with ``overwrite``.
"""

from __future__ import annotations

import io
import json
import math
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.dataset.action_layout import EXPERTS, GROUPS, WHOLE_BODY_FIELDS, ActionField
from hmc_app.dataset.dataset import HmcDataset, is_dataset, load_dataset
from hmc_app.dataset.output_folder import check_out, move_into_place, staging_folder
from hmc_app.dataset.statistics import ImageMoments
from hmc_app.errors import DatasetError

__all__ = [
    "CODEBASE_VERSION",
    "export_lerobot",
    "is_lerobot_dataset",
    "lerobot_features",
    "policy_action",
    "PolicyAction",
    "TASK_TEXT",
]

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk directory (LeRobot's default)
DATA_FILES_SIZE_IN_MB = 100  # a new data file starts past this size (LeRobot's default)
VIDEO_FILES_SIZE_IN_MB = 500
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
HMC_META = "meta/hmc_dataset.json"
ROBOT_TYPE = "unitree_g1"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
#: A numeric feature entry whose std over the frames is at most this is constant; its std
#: is written as 1 in the statistics.
STD_FLOOR = 1e-8

#: The natural-language task of each hmc task (LeRobot's ``task``); others use the task's name.
TASK_TEXT = {
    "wipe_table": "Wipe the marked region of the table with the palm.",
    "lift_bottle": "Lift the bottle between both palms and hold it.",
    "open_drawer": "Crouch and open the latched drawer.",
}
_DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: The action groups exported as per-group features (``whole_body`` is ``hmc.whole_body``).
ACTION_GROUPS: tuple[str, ...] = tuple(g for g in GROUPS if g != "whole_body")
_AXES = ("x", "y", "z")
_TWIST = ("x", "y", "z", "rx", "ry", "rz")
_COLS6D = ("c0x", "c0y", "c0z", "c1x", "c1y", "c1z")  # the first two columns of the rotation
_WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")


# -- names ---------------------------------------------------------------------------------------
def _joint_names() -> list[str]:
    from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS

    return [j.removesuffix("_joint") for j in UPPER_BODY_JOINTS]


def _entry_names(f: ActionField) -> list[str]:
    """One name per entry of an action field, e.g. 'palm_position.left.x', 'q_d.waist_yaw'."""
    joints = _joint_names()
    if f.shape == (len(joints),):
        return [f"{f.name}.{j}" for j in joints]
    if f.name == "weights":
        return [f"weights.{e}" for e in EXPERTS]
    if f.name == "whole_body":
        return [f"whole_body.{k}" for k in WHOLE_BODY_FIELDS]
    if len(f.shape) == 2 and f.shape[0] == 2:
        sub = {3: _AXES, 6: _COLS6D if f.name.endswith("_6d") else _TWIST}.get(f.shape[1])
        if sub is not None:
            return [f"{f.name}.{hand}.{s}" for hand in ("left", "right") for s in sub]
    return [f"{f.name}.{i}" for i in range(f.size)]


def _state_names(ds: HmcDataset) -> list[str]:
    joints = _joint_names()
    per = {
        "q": joints,
        "dq": joints,
        "imu_quat": ("w", "x", "y", "z"),
        "imu_gyro": _AXES,
        "palm_wrench_left": _WRENCH,
        "palm_wrench_right": _WRENCH,
    }
    names = []
    for p in ds.meta["proprio_layout"]:
        sub = per.get(p["name"])
        if sub is None or len(sub) != p["size"]:
            sub = [str(i) for i in range(p["size"])]
        names += [f"{p['name']}.{s}" for s in sub]
    return names


def lerobot_features(ds: HmcDataset) -> dict[str, dict[str, Any]]:
    """The ``features`` of info.json for an hmc dataset (see the module docstring)."""
    size = int(ds.meta["image_size"])
    action_names = [n for f in ds.layout for n in _entry_names(f)]
    plan = policy_action(ds)
    feats: dict[str, dict[str, Any]] = {
        "observation.images.head": {
            "dtype": "image",
            "shape": [size, size, 3],
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": [ds.arrays["proprio"].shape[1]], "names": _state_names(ds)},
        "action": {"dtype": "float32", "shape": [len(plan.columns)], "names": plan.names},
        "hmc.action_unified": {"dtype": "float32", "shape": [ds.layout.size], "names": action_names},
        "hmc.action_mask": {"dtype": "bool", "shape": [ds.layout.size], "names": action_names},
    }
    for g in ACTION_GROUPS:
        names = [n for f in ds.layout if f.group == g for n in _entry_names(f)]
        feats[f"hmc.action.{g}"] = {"dtype": "float32", "shape": [len(names)], "names": names}
    feats.update(
        {
            "hmc.expert_applies": {"dtype": "bool", "shape": [len(EXPERTS)], "names": list(EXPERTS)},
            "hmc.modality": {"dtype": "int64", "shape": [1], "names": None},
            "hmc.router_target": {"dtype": "float32", "shape": [len(EXPERTS)], "names": list(EXPERTS)},
            "hmc.router_valid": {"dtype": "bool", "shape": [1], "names": None},
            "hmc.whole_body": {"dtype": "float32", "shape": [len(WHOLE_BODY_FIELDS)], "names": list(WHOLE_BODY_FIELDS)},
            "hmc.camera_valid": {"dtype": "bool", "shape": [1], "names": None},
            "hmc.position_only": {"dtype": "bool", "shape": [1], "names": None},
            "hmc.robot_time": {"dtype": "float64", "shape": [1], "names": None},
        }
    )
    feats.update({k: dict(v) for k, v in _DEFAULT_FEATURES.items()})
    return feats


@dataclass(frozen=True)
class PolicyAction:
    """What the export's ``action`` holds: `columns` of the unified action (indices), their
    `names`, and per column the `fill` that stands where its field does not apply."""

    columns: np.ndarray
    names: list[str]
    fill: np.ndarray

    def of(self, action: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The ``action`` of frames (N, A) of the unified action and its mask."""
        return np.where(mask[:, self.columns], action[:, self.columns], self.fill[None]).astype(np.float32)


def policy_action(ds: HmcDataset) -> PolicyAction:
    """The ``action`` a LeRobot policy learns from this dataset: the command the
    HMC-Controller executed. The fields every expert shares (palm pose targets, joint
    targets), the blend weights, the whole-body command, and the profile fields (gains,
    task frame, force) of each expert that applies somewhere in the dataset; a field that
    applies in no frame is left out (it would be constant). Where a field does not apply in
    a frame (an expert outside the blend there, the weights of position-only data), it
    holds the mean of its applying values instead of the unified action's zero, so it adds
    no spurious mode; ``hmc.action_mask`` says which entries apply."""
    action = np.asarray(ds.arrays["action"], dtype=np.float64)
    mask = np.asarray(ds.arrays["action_mask"], dtype=bool)
    columns, names, fill = [], [], []
    for f in ds.layout:
        idx = np.arange(f.offset, f.offset + f.size)
        applies = mask[:, idx]
        if not applies.any():
            continue
        counts = applies.sum(axis=0)
        means = np.where(counts > 0, (action[:, idx] * applies).sum(axis=0) / np.maximum(counts, 1), 0.0)
        columns.extend(idx.tolist())
        names.extend(_entry_names(f))
        fill.extend(means.tolist())
    return PolicyAction(np.asarray(columns, dtype=int), names, np.asarray(fill, dtype=np.float64))


# -- checks --------------------------------------------------------------------------------------
def is_lerobot_dataset(path: str | Path) -> bool:
    """True if `path` is a directory holding a LeRobot dataset's meta/info.json."""
    info = Path(path) / "meta" / "info.json"
    if not info.is_file():
        return False
    try:
        return "codebase_version" in json.loads(info.read_text())
    except (OSError, ValueError, TypeError):
        return False


def _check_out(out: Path, overwrite: bool) -> None:
    check_out(out, overwrite, holds=is_lerobot_dataset, kind="a LeRobot dataset", other="a LeRobot dataset")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise DatasetError("hmc data export-lerobot needs pyarrow (pip install pyarrow)") from None
    return pa, pq


def _fps(ds: HmcDataset) -> int:
    rate = float(ds.meta["rate_hz"])
    if not (math.isfinite(rate) and abs(rate - round(rate)) < 1e-9 and round(rate) >= 1):
        raise DatasetError(
            f"{ds.path}: built at {rate:g} Hz, but LeRobot needs a whole number of frames per "
            "second; rebuild it with `hmc data build --rate N` (N an integer)"
        )
    return int(round(rate))


# -- columns -------------------------------------------------------------------------------------
def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG")
    return buf.getvalue()


def _episode_columns(
    ds: HmcDataset, e: int, task_index: int, fps: int, plan: PolicyAction
) -> dict[str, np.ndarray | list]:
    """Every feature of episode `e` as an array with the frame index first (images: PNG bytes)."""
    sl = ds.episode_slice(e)
    a = {name: np.asarray(arr[sl]) for name, arr in ds.arrays.items()}
    n = sl.stop - sl.start
    action, mask = a["action"], a["action_mask"]
    pngs: list[bytes] = []
    prev = None
    for img in a["image"]:  # the held frame repeats between camera images: encode it once
        if prev is None or not np.array_equal(img, prev):
            png = _png(img)
        pngs.append(png)
        prev = img
    cols: dict[str, np.ndarray | list] = {
        "observation.images.head": pngs,
        "observation.state": a["proprio"].astype(np.float32),
        "action": plan.of(action, mask),
        "hmc.action_unified": action.astype(np.float32),
        "hmc.action_mask": mask.astype(bool),
    }
    for g in ACTION_GROUPS:
        cols[f"hmc.action.{g}"] = action[:, ds.layout.group_mask(g)].astype(np.float32)
    cols.update(
        {
            "hmc.expert_applies": np.stack([mask[:, ds.layout.group_mask(g)].all(axis=1) for g in EXPERTS], axis=1),
            "hmc.modality": a["modality"].astype(np.int64),
            "hmc.router_target": a["router_target"].astype(np.float32),
            "hmc.router_valid": a["router_valid"].astype(bool),
            "hmc.whole_body": a["whole_body"].astype(np.float32),
            "hmc.camera_valid": a["image_valid"].astype(bool),
            "hmc.position_only": a["position_only"].astype(bool),
            "hmc.robot_time": a["time"].astype(np.float64),
            "timestamp": (np.arange(n) / fps).astype(np.float32),
            "frame_index": a["frame_index"].astype(np.int64),
            "episode_index": np.full(n, e, dtype=np.int64),
            "index": np.arange(sl.start, sl.stop, dtype=np.int64),
            "task_index": np.full(n, task_index, dtype=np.int64),
        }
    )
    return cols


def _arrow_table(pa, features: dict[str, dict], cols: dict[str, Any]):
    arrays, names = [], []
    image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for name, ft in features.items():
        v = cols[name]
        if ft["dtype"] == "image":
            arr = pa.array([{"bytes": b, "path": None} for b in v], type=image_type)
        elif ft["shape"] == [1]:
            arr = pa.array(np.asarray(v).reshape(-1))
        else:
            flat = np.ascontiguousarray(v).reshape(-1)
            arr = pa.FixedSizeListArray.from_arrays(pa.array(flat), int(ft["shape"][0]))
        arrays.append(arr)
        names.append(name)
    return pa.Table.from_arrays(arrays, names=names)


# -- statistics ----------------------------------------------------------------------------------
def _numeric_stats(x: np.ndarray, quantiles: bool) -> dict[str, list]:
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    out = {
        "min": x.min(axis=0).tolist(),
        "max": x.max(axis=0).tolist(),
        "mean": x.mean(axis=0).tolist(),
        # A constant entry's std is written as 1, so mean/std normalisation maps it to 0
        # rather than dividing by zero (its min, max and mean say it is constant).
        "std": np.where(x.std(axis=0) > STD_FLOOR, x.std(axis=0), 1.0).tolist(),
        "count": [int(len(x))],
    }
    if quantiles:
        for q, v in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0)):
            out[f"q{round(q * 100):02d}"] = v.tolist()
    return out


def _image_stats(m: ImageMoments, frames: int) -> dict[str, list]:
    """LeRobot's per-channel stats of uint8 images in [0, 1], shaped (3, 1, 1), from their
    pixel histograms (exact, quantiles included); count: the frames."""

    def shaped(v) -> list:
        return np.asarray(v, dtype=float).reshape(3, 1, 1).tolist()

    r = m.result()  # mean, std, min, max, already in [0, 1]
    out = {k: shaped(r[k]) for k in ("min", "max", "mean", "std")}
    out["count"] = [int(frames)]
    if m.count:
        for q in QUANTILES:
            out[f"q{round(q * 100):02d}"] = shaped(m.quantile(q) / 255.0)
    return out


def _episode_stats(features: dict[str, dict], cols: dict[str, Any], images: np.ndarray) -> dict[str, dict]:
    out = {}
    for name, ft in features.items():
        if ft["dtype"] == "image":
            m = ImageMoments()
            m.add(images)
            out[name] = _image_stats(m, len(images))
        else:
            out[name] = _numeric_stats(cols[name], quantiles=True)
    return out


# -- metadata files ------------------------------------------------------------------------------
def _write_tasks(pa, pq, path: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas writes LeRobot's task table: the task text is the (named)
    index, ``task_index`` the column; pandas metadata makes ``pd.read_parquet`` restore it."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), type=pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    pq.write_table(table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}), path)


def _write_json(path: Path, data: Any) -> None:
    with open(path, "w") as f:
        json.dump(data, f, indent=4, ensure_ascii=False)
        f.write("\n")


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


# -- export --------------------------------------------------------------------------------------
def export_lerobot(
    source: str | Path | Sequence[str | Path],
    out: str | Path,
    *,
    overwrite: bool = False,
    build_options: dict[str, Any] | None = None,
    data_file_mb: float = DATA_FILES_SIZE_IN_MB,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Write the LeRobot v3.0 dataset of `source` into the directory `out` and return it.

    source: an hmc dataset directory (from `build_dataset`), or recordings (MCAP files or
    folders, one path or a list), which are built first with `build_options` (keyword
    arguments of `build_dataset`: rate, image_size, chunk, position_only, recover,
    router_tau); overwrite: replace an existing LeRobot dataset at `out`; data_file_mb:
    start a new data file past this size; log: called with progress lines.

    Raises `DatasetError` / `RecordingError` (both `HmcError`) for bad input before anything
    is written; an export that fails later leaves nothing at `out`.
    """
    pa, pq = _pyarrow()
    log = log or (lambda line: None)
    sources = [source] if isinstance(source, (str, Path)) else list(source)
    out = Path(out)
    dataset_dir = None
    if len(sources) == 1 and is_dataset(sources[0]):
        dataset_dir = Path(sources[0])
        if build_options:
            raise DatasetError(
                f"{dataset_dir}: is a built dataset; build options ({', '.join(sorted(build_options))}) "
                "apply to recordings only"
            )
    else:
        from hmc_app.dataset.build import collect_recordings

        for s in sources:
            p = Path(s)
            if p.is_dir() and (p / "meta.json").exists():
                raise DatasetError(
                    f"{p}: not an hmc dataset (its meta.json is not an hmc dataset's); give a "
                    "directory from `hmc data build`, or recordings"
                )
            if p.is_dir() and not any(q.is_file() for q in p.glob("*.mcap")):
                raise DatasetError(f"{p}: neither an hmc dataset (no meta.json) nor a folder of .mcap recordings")
        collect_recordings(sources)  # one clear error for missing / empty inputs, before anything is written
    _check_out(out, overwrite)
    if dataset_dir is not None:
        _fps(load_dataset(dataset_dir))  # a bad rate fails before anything is written
    elif build_options and "rate" in build_options:
        r = float(build_options["rate"])
        if abs(r - round(r)) > 1e-9:
            raise DatasetError(f"--rate {r:g}: LeRobot needs a whole number of frames per second")

    tmp = staging_folder(out)
    try:
        if dataset_dir is None:
            from hmc_app.dataset.build import build_dataset

            dataset_dir = build_dataset(sources, tmp / "_hmc_dataset", log=log, **(build_options or {}))
        ds = load_dataset(dataset_dir)
        _export_into(pa, pq, ds, tmp / "lerobot", data_file_mb, log)
        del ds
        shutil.rmtree(tmp / "_hmc_dataset", ignore_errors=True)
        move_into_place(tmp / "lerobot", out, holds=is_lerobot_dataset)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _export_into(pa, pq, ds: HmcDataset, root: Path, data_file_mb: float, log: Callable[[str], None]) -> None:
    fps = _fps(ds)
    features = lerobot_features(ds)
    plan = policy_action(ds)
    (root / "meta").mkdir(parents=True)
    tasks: list[str] = []
    for ep in ds.episodes:
        text = TASK_TEXT.get(ep.get("task") or "", ep.get("task") or "unknown task")
        if text not in tasks:
            tasks.append(text)

    image_moments = ImageMoments()
    numeric: dict[str, list[np.ndarray]] = {k: [] for k, ft in features.items() if ft["dtype"] != "image"}
    episode_rows: list[dict[str, Any]] = []
    chunk, file = 0, 0
    writer = None
    written = 0.0
    limit = data_file_mb * 1024 * 1024
    try:
        for e, ep in enumerate(ds.episodes):
            task = TASK_TEXT.get(ep.get("task") or "", ep.get("task") or "unknown task")
            cols = _episode_columns(ds, e, tasks.index(task), fps, plan)
            table = _arrow_table(pa, features, cols)
            if writer is not None and written > 0 and written + table.nbytes > limit:
                writer.close()
                writer = None
                chunk, file = _next_file(chunk, file)
                written = 0.0
            if writer is None:
                path = root / DATA_PATH.format(chunk_index=chunk, file_index=file)
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = pq.ParquetWriter(path, table.schema)
            writer.write_table(table)
            written += table.nbytes
            images = np.asarray(ds.arrays["image"][ds.episode_slice(e)])
            image_moments.add(images)
            for k in numeric:
                numeric[k].append(np.asarray(cols[k]))
            n = len(cols["index"])
            row: dict[str, Any] = {
                "episode_index": e,
                "tasks": [task],
                "length": n,
                "data/chunk_index": chunk,
                "data/file_index": file,
                "dataset_from_index": int(cols["index"][0]),
                "dataset_to_index": int(cols["index"][-1]) + 1,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
            }
            for feat, st in _episode_stats(features, cols, images).items():
                for stat, v in st.items():
                    row[f"stats/{feat}/{stat}"] = v
            row.update(
                {
                    "hmc/name": str(ep.get("name") or ""),
                    "hmc/task": str(ep.get("task") or ""),
                    "hmc/variation": str(ep.get("variation") or ""),
                    "hmc/seed": int(ep.get("seed") or 0),
                    "hmc/success": ep.get("success"),
                    "hmc/closed_cleanly": bool(ep.get("closed_cleanly")),
                    "hmc/position_only": bool(ep.get("position_only")),
                    "hmc/source": str(ep.get("source") or ""),
                    "hmc/robot_time_start": float(cols["hmc.robot_time"][0]),
                }
            )
            episode_rows.append(row)
            log(f"episode {e} ({ep.get('name')}): {n} frames -> {DATA_PATH.format(chunk_index=chunk, file_index=file)}")
    finally:
        if writer is not None:
            writer.close()

    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    columns = {k: [r[k] for r in episode_rows] for k in episode_rows[0]}
    success = pa.array(columns.pop("hmc/success"), type=pa.bool_())
    table = pa.table(columns)
    table = table.append_column("hmc/success", success)
    pq.write_table(table, episodes_path)
    _write_tasks(pa, pq, root / TASKS_PATH, tasks)

    stats = {}
    for name, ft in features.items():
        if ft["dtype"] == "image":
            stats[name] = _image_stats(image_moments, len(ds))
        else:
            stats[name] = _numeric_stats(np.concatenate(numeric[name]), quantiles=True)
    _write_json(root / "meta" / "stats.json", stats)
    _write_json(root / HMC_META, ds.meta)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": len(ds.episodes),
        "total_frames": len(ds),
        "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": data_file_mb,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": fps,
        "splits": {"train": f"0:{len(ds.episodes)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
    }
    _write_json(root / "meta" / "info.json", info)  # last: a directory without it is no dataset
