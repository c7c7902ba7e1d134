"""Reading episode files.

`read_episode(path)` returns an `Episode` with one `Series` of numpy arrays per channel
(values exactly as recorded; the palm rotation targets, stored as quaternions on
``/operator/palm_targets``, come back as rotation matrices) and the metadata. Files of
every version in `schema.READABLE_VERSIONS` read into the same `Episode`. A file that was not closed cleanly (the
recording process died) raises `RecordingError` unless `recover=True`, which returns what
its complete chunks hold. `hmc_app.record.check.check_recording` is the cheap look that
`hmc record check` prints.

Every problem with a file (missing, empty, not MCAP, truncated without `recover`, not an
hmc episode, unknown schema version, missing required channel, undecodable message) is one
`RecordingError` whose message names the file and the problem.
"""

from __future__ import annotations

import base64
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import orjson

from hmc_app.geometry import quaternion_xyzw_to_matrix
from hmc_app.record import schema as S
from hmc_app.record.episode_meta import RecordingError
from hmc_app.record.mcap_scan import ChannelMessages, scan_file, validate_scan
from hmc_app.record.protobuf_schema import MESSAGES, PACKAGE, decode_channel
from hmc_app.record.schema import EXPERTS

__all__ = ["Episode", "Series", "ImageSequence", "OperatorEvent", "read_episode", "episode_files"]


class OperatorEvent(NamedTuple):
    time: float
    kind: str
    data: dict[str, Any]


class Series:
    """The messages of one channel as arrays: `time` (N,) robot time [s] and one array per
    field, first axis the message index. Nested objects are flattened with dots
    ('hybrid.force', 'stages.grasped'); blend weights become (N, 4) in `EXPERTS` order.
    Fields are attributes (`series.q`) and items (`series['hybrid.force']`)."""

    def __init__(self, topic: str, fields: dict[str, np.ndarray]) -> None:
        self.topic = topic
        self.fields = fields
        if "time" not in fields:
            fields["time"] = np.zeros(0)

    def __len__(self) -> int:
        return len(self.fields["time"])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.fields[name]
        except KeyError:
            raise KeyError(f"{self.topic} has no field {name!r}; fields: {', '.join(self.fields)}") from None

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name in ("topic", "fields"):
            raise AttributeError(name)
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(f"{self.topic} has no field {name!r}; fields: {', '.join(self.fields)}") from None

    def keys(self) -> list[str]:
        return list(self.fields)

    def index_at(self, times) -> np.ndarray:
        """Index of the message in force at each of `times` (the last one at or before it;
        -1 before the first message). For on-change channels (command, profiles,
        whole body) this is the zero-order hold the controller applied."""
        return np.searchsorted(self.fields["time"], np.asarray(times, dtype=float), side="right") - 1

    def at(self, times) -> dict[str, np.ndarray]:
        """Every field sampled at `times` by zero-order hold; times before the first message
        take the first message. Raises `RecordingError` if the channel has no message."""
        if len(self) == 0:
            raise RecordingError(f"{self.topic} has no messages to sample")
        idx = np.clip(self.index_at(times), 0, None)
        return {k: v[idx] for k, v in self.fields.items()}


class ImageSequence:
    """Head-camera images, decoded lazily: `times` (N,) [s]; `images[i]` is an (H, W, 3)
    uint8 array; `jpeg(i)` the stored JPEG bytes."""

    def __init__(self, path: Path, times: np.ndarray, payloads: list[bytes]) -> None:
        self._path = path
        self.times = times
        self._payloads = payloads

    def __len__(self) -> int:
        return len(self._payloads)

    def jpeg(self, i: int) -> bytes:
        try:
            msg = json.loads(self._payloads[i])
            return base64.b64decode(msg["data"])
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"{self._path}: image {i} on {S.IMAGE} cannot be decoded ({exc})") from None

    def __getitem__(self, i: int) -> np.ndarray:
        from PIL import Image, UnidentifiedImageError

        data = self.jpeg(i)
        try:
            with Image.open(io.BytesIO(data)) as im:
                return np.asarray(im.convert("RGB"))
        except (UnidentifiedImageError, OSError) as exc:
            raise RecordingError(f"{self._path}: image {i} on {S.IMAGE} is not a readable image ({exc})") from None

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


@dataclass
class Episode:
    """One recorded episode.

    meta: the ``hmc.episode`` record (task, variation, seed (int), robot_sha256,
    scene_sha256, software_version, schema_version (int), experts, joints (lists),
    start_time_ns (int), control_dt (float), camera_every (int), source, operator, notes
    and user fields); result: the ``hmc.result`` record (success: bool or None, stages:
    dict, ticks, duration) or None when the file was not closed cleanly; closed_cleanly;
    recovered_chunks: complete chunks read.

    Per-tick series (one message per control tick): state (q, dq, tau, imu_quat, imu_gyro,
    imu_acc where recorded, motor_temperature), motor (q_d, dq_d, kp, kd, tau_ff), status (tick, weights (N, 4),
    mode, modality), wrench_estimate (left, right (N, 6)), force_truth (left, right (N, 3)).
    On-change series: command (modality, weights, q_d, dq_d, palm_position (N, 2, 3),
    palm_rotation (N, 2, 3, 3), palm_velocity (N, 2, 6); the palm pose from
    ``/operator/palm_targets`` in version 2 files), profiles ('<expert>.<gain>'),
    whole_body (vx, vy, yaw_rate, base_height, waist_roll, waist_pitch, waist_yaw).
    task: sampled task status (success, failure, stages.*, metrics.*); events; images;
    scene: the simulator's whole qpos (N, nq) at 50 Hz (``/truth/scene``; empty in files
    made before it was recorded).
    """

    path: Path
    meta: dict[str, Any]
    result: dict[str, Any] | None
    closed_cleanly: bool
    recovered_chunks: int
    state: Series
    motor: Series
    status: Series
    wrench_estimate: Series
    force_truth: Series
    command: Series
    profiles: Series
    whole_body: Series
    task: Series
    events: list[OperatorEvent]
    images: ImageSequence
    scene: Series

    # Shorthands the dataset builder uses most.
    @property
    def time(self) -> np.ndarray:
        return self.state.time

    @property
    def weights(self) -> np.ndarray:
        """(N, 4) filtered blend weights, `EXPERTS` order."""
        return self.status.weights

    @property
    def modality(self) -> np.ndarray:
        """(N,) the operator's modality id per tick (-1 before the first command)."""
        return self.status.modality

    @property
    def success(self) -> bool | None:
        return None if self.result is None else self.result["success"]

    @property
    def duration(self) -> float:
        t = self.state.time
        return float(t[-1] - t[0]) if len(t) else 0.0


def _flatten(msg: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in msg.items():
        if isinstance(v, dict):
            if k == "weights" and not prefix:
                yield k, [v.get(e, 0.0) for e in EXPERTS]
            elif k == "data" and not prefix:  # event payloads stay objects
                yield k, v
            else:
                yield from _flatten(v, f"{prefix}{k}.")
        else:
            yield prefix + k, v


def _columns(messages: list[dict[str, Any]]) -> dict[str, list]:
    """Flattened fields (`_flatten`) as columns, None where a message lacks one."""
    columns: dict[str, list] = {}
    for n, msg in enumerate(messages):
        for k, v in _flatten(msg):
            col = columns.get(k)
            if col is None:
                col = columns[k] = [None] * n
            col.append(v)
        for col in columns.values():
            if len(col) < n + 1:
                col.append(None)
    return columns


def _loads(raw: bytes) -> Any:
    """One JSON message: orjson, or the standard library for the NaN and Infinity literals
    that orjson refuses and `json` once wrote."""
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError:
        return json.loads(raw)


def _series(path: Path, topic: str, payloads: list[bytes]) -> Series:
    messages = []
    for i, raw in enumerate(payloads):
        try:
            msg = _loads(raw)
            if not isinstance(msg, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            raise RecordingError(f"{path}: message {i} on {topic} is not valid JSON ({exc})") from None
        messages.append(msg)
    keys = messages[0].keys() if messages else {}.keys()
    if all(m.keys() == keys for m in messages) and not any(type(v) is dict for m in messages for v in m.values()):
        # every message has the same flat fields (the 500 Hz channels): a column per field
        columns = {k: [m[k] for m in messages] for k in keys}
    else:
        columns = _columns(messages)
    fields: dict[str, np.ndarray] = {}
    for k, col in columns.items():
        first = col[0] if col else None
        try:
            # numbers, arrays of one shape, strings or flags, done in C (a float's dtype given:
            # numpy's type discovery over nested lists costs more than the conversion)
            arr = np.array(col, dtype=float) if type(first) is float or type(first) is list else np.asarray(col)
        except (ValueError, TypeError):
            arr = None  # arrays that change shape, or nulls (NaN) among the numbers: see below
        if arr is not None and arr.dtype != object:
            fields[k] = arr
            continue
        if all(isinstance(v, str) for v in col):
            arr = np.array(col, dtype=str)
        elif (
            all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in col)
            and any(v is not None for v in col)
            and any(v is None for v in col)
        ):
            # a number that was NaN or infinite is written as null (JSON has no NaN), and a
            # field missing from some messages is None here too: NaN in a float column
            arr = np.array([np.nan if v is None else v for v in col], dtype=float)
        elif any(v is None or isinstance(v, (str, dict)) for v in col):
            arr = np.empty(len(col), dtype=object)
            for i, v in enumerate(col):
                arr[i] = v
        else:
            try:
                arr = np.asarray(col)
            except ValueError as exc:
                raise RecordingError(f"{path}: field {k!r} on {topic} changes shape between messages ({exc})") from None
        fields[k] = arr
    if "time" in fields and fields["time"].dtype != object:
        fields["time"] = fields["time"].astype(float)
    return Series(topic, fields)


def _protobuf_series(path: Path, topic: str, message: str, payloads: list[bytes]) -> Series:
    """A protobuf channel's messages as a Series (`protobuf_schema.decode_channel`)."""
    if message.removeprefix(f"{PACKAGE}.") not in MESSAGES:
        raise RecordingError(f"{path}: {topic} holds {message!r} messages, which this hmc_app does not know")
    try:
        fields = decode_channel(message, payloads)
    except ValueError as exc:
        raise RecordingError(f"{path}: {topic}: {exc}") from None
    return Series(topic, fields)


def _typed_meta(meta: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = dict(meta)
    for k, conv in (
        ("seed", int),
        ("schema_version", int),
        ("start_time_ns", int),
        ("camera_every", int),
        ("control_dt", float),
    ):
        if k in out:
            try:
                out[k] = conv(out[k])
            except ValueError:
                pass
    for k in ("experts", "joints"):
        if k in out:
            try:
                out[k] = json.loads(out[k])
            except ValueError:
                pass
    return out


def _typed_result(result: dict[str, str] | None) -> dict[str, Any] | None:
    if result is None:
        return None
    out: dict[str, Any] = dict(result)
    out["success"] = {"true": True, "false": False}.get(result.get("success", ""), None)
    try:
        out["stages"] = json.loads(result.get("stages", "{}") or "{}")
    except ValueError:
        out["stages"] = {}
    for k, conv in (("ticks", int), ("duration", float), ("images", int), ("queue_waits", int)):
        if k in out:
            try:
                out[k] = conv(out[k])
            except ValueError:
                pass
    return out


def read_episode(path: str | Path, *, recover: bool = False) -> Episode:
    """Read an episode file. A file not closed cleanly raises `RecordingError` unless
    `recover=True` (then the complete chunks are returned and `closed_cleanly` is False)."""
    scan = scan_file(path)
    meta = validate_scan(scan)
    result = scan.metadata.get(S.RESULT_METADATA)
    clean = scan.footer and result is not None
    p = scan.path
    if not clean and not recover:
        raise RecordingError(
            f"{p}: truncated, the recording was not closed cleanly ({scan.problem or 'no result record'}); "
            f"{scan.chunks} complete chunks can be recovered: read it with recover=True, "
            f"or see `hmc record check {p}`"
        )
    by_topic: dict[str, tuple[str, ChannelMessages]] = {}
    for cid, ch in scan.channels.items():
        kept = scan.messages.get(cid, ChannelMessages())
        schema = scan.schemas.get(ch.schema_id)
        encoding = f"protobuf:{schema.name}" if ch.message_encoding == "protobuf" and schema else ch.message_encoding
        if ch.topic in by_topic:
            _, before = by_topic[ch.topic]
            kept = ChannelMessages(before.log_time + kept.log_time, before.data + kept.data)
        by_topic[ch.topic] = (encoding, kept)

    def payloads(topic: str) -> list[bytes]:
        return by_topic[topic][1].data if topic in by_topic else []

    def series(topic: str) -> Series:
        encoding = by_topic[topic][0] if topic in by_topic else "json"
        if encoding.startswith("protobuf:"):
            return _protobuf_series(p, topic, encoding.removeprefix("protobuf:"), payloads(topic))
        return _series(p, topic, payloads(topic))

    events = []
    for i, raw in enumerate(payloads(S.EVENTS)):
        try:
            e = json.loads(raw)
            events.append(OperatorEvent(float(e["time"]), str(e["kind"]), dict(e.get("data") or {})))
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"{p}: event {i} on {S.EVENTS} cannot be decoded ({exc})") from None
    start = int(meta.get("start_time_ns", "0") or 0)
    img = by_topic.get(S.IMAGE, ("json", ChannelMessages()))[1]
    images = ImageSequence(p, (np.array(img.log_time, dtype=np.int64) - start) / 1e9, img.data)
    command = series(S.COMMAND)
    if meta.get("schema_version") != "1":  # version 2 on: the palm targets are foxglove.PosesInFrame
        command = _with_palm_targets(p, command, payloads(S.PALM_TARGETS), clean)
    return Episode(
        p,
        _typed_meta(meta),
        _typed_result(result),
        clean,
        scan.chunks,
        series(S.STATE),
        series(S.MOTOR),
        series(S.STATUS),
        series(S.WRENCH),
        series(S.TRUTH_FORCE),
        command,
        series(S.PROFILES),
        series(S.WHOLE_BODY),
        series(S.TASK),
        events,
        images,
        series(S.SCENE),
    )


def _palm_targets(path: Path, payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """times (N,), positions (N, 2, 3), quaternions (N, 2, 4) (x, y, z, w) of the
    ``/operator/palm_targets`` messages."""
    n = len(payloads)
    times, pos, quat = np.empty(n), np.empty((n, 2, 3)), np.empty((n, 2, 4))
    for i, raw in enumerate(payloads):
        try:
            msg = json.loads(raw)
            poses = msg["poses"]
            if len(poses) != 2:
                raise ValueError(f"{len(poses)} poses, expected 2 (left, right)")
            times[i] = float(msg["time"])
            for h, pose in enumerate(poses):
                pp, qq = pose["position"], pose["orientation"]
                pos[i, h] = (pp["x"], pp["y"], pp["z"])
                quat[i, h] = (qq["x"], qq["y"], qq["z"], qq["w"])
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"{path}: message {i} on {S.PALM_TARGETS} cannot be decoded ({exc})") from None
    if n and not np.all(np.linalg.norm(quat, axis=-1) > 0.5):
        raise RecordingError(f"{path}: {S.PALM_TARGETS} holds an orientation that is not a unit quaternion")
    return times, pos, quat


def _with_palm_targets(path: Path, command: Series, payloads: list[bytes], clean: bool) -> Series:
    """The command series with ``palm_position`` (N, 2, 3) and ``palm_rotation`` (N, 2, 3, 3)
    from the palm-target poses written beside each command. A recovered file may end
    between a command and its poses: the unmatched tail command is dropped."""
    times, pos, quat = _palm_targets(path, payloads)
    n = len(command)
    if len(times) != n:
        if clean or len(times) > n or len(times) < n - 1:
            raise RecordingError(
                f"{path}: {len(times)} messages on {S.PALM_TARGETS} for {n} on {S.COMMAND} "
                "(every command has its palm targets)"
            )
        command = Series(command.topic, {k: v[: len(times)] for k, v in command.fields.items()})
        n = len(times)
    if n and not np.array_equal(times, np.asarray(command.time, dtype=float)):
        raise RecordingError(f"{path}: the messages on {S.PALM_TARGETS} are not at the times of those on {S.COMMAND}")
    fields = dict(command.fields)
    fields["palm_position"] = pos
    fields["palm_rotation"] = quaternion_xyzw_to_matrix(quat) if n else np.zeros((0, 2, 3, 3))
    return Series(command.topic, fields)


def episode_files(paths) -> list[tuple[Path, Path | None]]:
    """The episode files named by `paths`, each with the folder it was listed from: a file
    as given (folder None), a folder expanded to its ``*.mcap`` files in name order (not
    recursive). Raises `RecordingError` for a missing path or a folder without recordings."""
    out: list[tuple[Path, Path | None]] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(q for q in p.glob("*.mcap") if q.is_file())
            if not found:
                raise RecordingError(f"{p}: folder holds no .mcap recordings")
            out.extend((q, p) for q in found)
        elif p.exists():
            out.append((p, None))
        else:
            raise RecordingError(f"{p}: no such file or folder")
    return out
