"""The recorder's writer process: protobuf and JSON encoding, JPEG compression and MCAP writing.

It runs in its own process (`python -m hmc_app.record._writer_process`) so that encoding at 500 Hz does not
compete with the control loop for the GIL. It imports neither MuJoCo nor the controller.
Messages from `EpisodeRecorder` arrive on stdin as length-prefixed pickles, in order
(first a dict with path, start_ns, episode, joints, options):

* ("batch", [item, ...]): one control block's items in order, each one of
  ("layout", [(name, size), ...]) (once, first), ("ticks", block (n, width) float64, modes),
  ("command", t, dict), ("profiles", t, gains), ("whole_body", t, dict), ("task", t, dict),
  ("image", t, rgb), ("scene", t, qpos), ("event", t, bytes)
* ("close", result) or ("discard",)

Besides the messages named there it writes ``/operator/palm_targets`` (foxglove.PosesInFrame)
with every command and ``/tf`` (foxglove.FrameTransforms, the IMU orientation) every
`schema.TF_EVERY`-th tick; both are derived here, so the control loop pays nothing for them.

If the recording process dies without closing, this process sees its stdin close,
writes what it received and the MCAP summary, but no ``hmc.result``: the file reads back
with ``recover=True`` and reports "not closed cleanly".
"""

from __future__ import annotations

import base64
import errno
import io
import json
import os
import pickle
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

from hmc_app.geometry import matrix_to_quaternion_xyzw
from hmc_app.record import schema as S
from hmc_app.record.protobuf_schema import message_class

EXPERTS = S.EXPERTS
_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def _dumps(obj) -> bytes:
    """Compact JSON (orjson, ~10x the standard library's speed; numpy arrays and scalars
    written as numbers with the shortest round-tripping repr, as `json` does)."""
    return orjson.dumps(obj, option=_OPTIONS)


_ZERO3 = {"x": 0.0, "y": 0.0, "z": 0.0}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(position, rotation) -> dict:
    x, y, z, w = matrix_to_quaternion_xyzw(rotation)
    px, py, pz = (float(v) for v in position)
    return {"position": {"x": px, "y": py, "z": pz}, "orientation": {"x": x, "y": y, "z": z, "w": w}}


def _same_gains(a: dict, b: dict | None) -> bool:
    if b is None or a.keys() != b.keys():
        return False
    for e, d in a.items():
        if d.keys() != b[e].keys():
            return False
        for k, v in d.items():
            if not np.array_equal(v, b[e][k]):
                return False
    return True


class _EpisodeWriter:
    def __init__(
        self,
        path: Path,
        start_ns: int,
        episode: dict[str, str],
        joints: list[str],
        chunk_seconds: float,
        jpeg_quality: int,
        image_every: int,
    ) -> None:
        self.path = path
        self.start_ns = start_ns
        self.chunk_seconds = chunk_seconds
        self.jpeg_quality = jpeg_quality
        self.image_every = image_every
        self.file = open(path, "r+b")
        self.file.truncate(0)
        self.writer = Writer(self.file, chunk_size=64 * 1024 * 1024, compression=CompressionType.ZSTD)
        self.writer.start(profile=S.PROFILE, library=f"hmc_app {episode.get('software_version', '')}")
        self.ids: dict[str, int] = {}
        for spec in S.CHANNELS.values():
            sid = self.writer.register_schema(spec.schema_name, S.schema_encoding(spec), S.schema_bytes(spec))
            md = {"schema_version": str(S.SCHEMA_VERSION)}
            if spec.topic in (S.STATE, S.MOTOR):
                md["joints"] = json.dumps(joints)
            if spec.topic == S.IMAGE:
                md["frame_id"] = "head_camera"
            if spec.topic == S.PALM_TARGETS:
                md["frame_id"] = S.PELVIS_FRAME
                md["hands"] = json.dumps(list(S.HANDS))
            self.ids[spec.topic] = self.writer.register_channel(spec.topic, spec.encoding, sid, md)
        self.writer.add_metadata(S.EPISODE_METADATA, episode)
        self.writer.flush()
        self.file.flush()
        self.layout: list[tuple[str, slice]] = []
        self.last_flush = 0.0
        self.last_gains: dict | None = None
        self.images_seen = 0
        self.images = 0

    def write(self, topic: str, t: float, payload: bytes) -> None:
        ns = self.start_ns + int(round(t * 1e9))
        self.writer.add_message(self.ids[topic], ns, payload, ns)

    def set_layout(self, sizes: list[tuple[str, int]]) -> None:
        start = 0
        self.layout = []
        for name, size in sizes:
            self.layout.append((name, slice(start, start + size)))
            start += size

    def ticks(self, block: np.ndarray, modes: list[str]) -> None:
        block = np.ascontiguousarray(block, dtype=np.float64)
        cols = {name: block[:, sl] for name, sl in self.layout}
        time_, tick, modality = (
            cols["time"][:, 0].tolist(),
            cols["tick"][:, 0].astype(int).tolist(),
            cols["modality"][:, 0].astype(int).tolist(),
        )
        # rows as lists: the message constructors take lists several times faster than arrays
        q, dq, tau, quat, gyro, acc, temp = (
            cols[k].tolist() for k in ("q", "dq", "tau", "imu_quat", "imu_gyro", "imu_acc", "motor_temperature")
        )
        q_d, dq_d, kp, kd, tau_ff = (cols[k].tolist() for k in ("q_d", "dq_d", "kp", "kd", "tau_ff"))
        weights, wrench, truth = cols["weights"].tolist(), cols["wrench"].tolist(), cols["force_truth"].tolist()
        w = self.write
        state, motor, status, wrenches, forces, blend = (
            message_class(n)
            for n in ("RobotState", "MotorCommand", "ControlStatus", "PalmWrenches", "PalmForces", "BlendWeights")
        )
        for i, mode in enumerate(modes):
            t = time_[i]
            msg = state(
                time=t,
                q=q[i],
                dq=dq[i],
                tau=tau[i],
                imu_quat=quat[i],
                imu_gyro=gyro[i],
                imu_acc=acc[i],
                motor_temperature=temp[i],
            )
            w(S.STATE, t, msg.SerializeToString())
            msg = motor(time=t, q_d=q_d[i], dq_d=dq_d[i], kp=kp[i], kd=kd[i], tau_ff=tau_ff[i])
            w(S.MOTOR, t, msg.SerializeToString())
            g = weights[i]
            msg = status(time=t, tick=tick[i], weights=blend(**dict(zip(EXPERTS, g))), mode=mode, modality=modality[i])
            w(S.STATUS, t, msg.SerializeToString())
            e = wrench[i]
            w(S.WRENCH, t, wrenches(time=t, left=e[:6], right=e[6:]).SerializeToString())
            f = truth[i]
            w(S.TRUTH_FORCE, t, forces(time=t, left=f[:3], right=f[3:]).SerializeToString())
            if tick[i] % S.TF_EVERY == 0:
                qw, qx, qy, qz = quat[i]
                w(
                    S.TF,
                    t,
                    _dumps(
                        {
                            "transforms": [
                                {
                                    "timestamp": _stamp(self.start_ns + int(round(t * 1e9))),
                                    "parent_frame_id": S.WORLD_FRAME,
                                    "child_frame_id": S.PELVIS_FRAME,
                                    "translation": _ZERO3,
                                    "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
                                }
                            ],
                            "time": t,
                        }
                    ),
                )
            if t - self.last_flush >= self.chunk_seconds:
                self.flush()
                self.last_flush = t

    def flush(self) -> None:
        self.writer.flush()  # finishes the chunk and flushes the file to the OS

    def command(self, t: float, c: dict) -> None:
        m = int(c["modality"])
        g = np.asarray(c["weights"], dtype=float).tolist()
        self.write(
            S.COMMAND,
            t,
            _dumps(
                {
                    "time": t,
                    "modality": m,
                    "modality_name": EXPERTS[m] if 0 <= m < len(EXPERTS) else "",
                    "weights": dict(zip(EXPERTS, g)),
                    **{k: np.asarray(c[k], dtype=float).tolist() for k in ("q_d", "dq_d", "palm_velocity")},
                }
            ),
        )
        pos = np.asarray(c["palm_position"], dtype=float).reshape(2, 3)
        rot = np.asarray(c["palm_rotation"], dtype=float).reshape(2, 3, 3)
        self.write(
            S.PALM_TARGETS,
            t,
            _dumps(
                {
                    "timestamp": _stamp(self.start_ns + int(round(t * 1e9))),
                    "frame_id": S.PELVIS_FRAME,
                    "poses": [_pose(pos[h], rot[h]) for h in range(2)],
                    "time": t,
                }
            ),
        )

    def profiles(self, t: float, gains: dict) -> None:
        gains = {e: {k: np.asarray(v, dtype=float) for k, v in d.items()} for e, d in gains.items()}
        if _same_gains(gains, self.last_gains):
            return
        self.last_gains = gains
        body = {e: {k: v.tolist() for k, v in d.items()} for e, d in gains.items()}
        self.write(S.PROFILES, t, _dumps({"time": t, **body}))

    def whole_body(self, t: float, wb: dict) -> None:
        self.write(S.WHOLE_BODY, t, _dumps({"time": t, **{k: float(v) for k, v in wb.items()}}))

    def task(self, t: float, s: dict) -> None:
        self.write(S.TASK, t, _dumps({"time": t, **s}))

    def image(self, t: float, rgb: np.ndarray) -> None:
        self.images_seen += 1
        if (self.images_seen - 1) % self.image_every:
            return
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(buf, format="JPEG", quality=self.jpeg_quality)
        ns = self.start_ns + int(round(t * 1e9))
        self.write(
            S.IMAGE,
            t,
            _dumps(
                {
                    "timestamp": _stamp(ns),
                    "frame_id": "head_camera",
                    "data": base64.b64encode(buf.getvalue()).decode("ascii"),
                    "format": "jpeg",
                    "time": t,
                }
            ),
        )
        self.images += 1

    def finish(self, result: dict[str, str] | None) -> None:
        if result is not None:
            result = dict(result, images=str(self.images))
            self.writer.add_metadata(S.RESULT_METADATA, result)
        self.writer.finish()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()


def _frames(stream) -> Iterator:
    """Length-prefixed pickles from the recorder, until the pipe closes."""
    while True:
        head = stream.read(8)
        if len(head) < 8:
            return
        n = int.from_bytes(head, "little")
        body = stream.read(n)
        if len(body) < n:
            return
        yield pickle.loads(body)


def _why(exc: BaseException) -> str:
    """The writer's failure in a line; a full disk (or a file-size or quota limit) by name."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        return f"the disk is full, writes fail ({exc.strerror or exc})"
    return f"{type(exc).__name__}: {exc}"


def _reply(line: str) -> None:
    sys.stdout.write(line.replace("\n", " ") + "\n")
    sys.stdout.flush()


def main() -> int:
    """Entry point of the writer process (`python -m hmc_app.record._writer_process`)."""
    frames = _frames(sys.stdin.buffer)
    try:
        init = next(frames)
        w = _EpisodeWriter(Path(init["path"]), init["start_ns"], init["episode"], init["joints"], **init["options"])
    except StopIteration:
        return 1
    except BaseException as exc:  # reported to the recorder
        _reply(f"error cannot write the recording: {exc}")
        return 1
    _reply("ready")
    failed = False
    for frame in frames:
        if failed:
            if frame[0] in ("close", "discard"):
                return 1
            continue
        try:
            for item in frame[1] if frame[0] == "batch" else (frame,):
                if _handle(w, item):
                    return 0
        except BaseException as exc:
            _reply(f"error {_why(exc)}")
            failed = True
            try:
                w.file.flush()
            except OSError:
                pass
    # The pipe closed without "close": the recording process died. Keep the data (summary
    # and footer, so the file reads), but no result record: it was not closed cleanly.
    if not failed:
        try:
            w.finish(None)
        except OSError:
            return 1
    return 0


def _handle(w: _EpisodeWriter, item: tuple) -> bool:
    """Apply one item; True once the episode is closed or discarded (the reply is sent)."""
    kind = item[0]
    if kind == "close":
        w.finish(item[1])
        _reply(f"closed {w.images}")
        return True
    if kind == "discard":
        w.file.close()
        w.path.unlink(missing_ok=True)
        _reply("closed 0")
        return True
    if kind == "layout":
        w.set_layout(item[1])
    elif kind == "ticks":
        w.ticks(item[1], item[2])
    elif kind == "event":
        w.write(S.EVENTS, item[1], item[2])
    elif kind == "scene":
        scene = message_class("SceneState")(time=item[1], qpos=np.asarray(item[2], dtype=float).tolist())
        w.write(S.SCENE, item[1], scene.SerializeToString())
    elif kind in ("command", "profiles", "whole_body", "task", "image"):
        getattr(w, kind)(item[1], item[2])
    else:
        raise ValueError(f"unknown item {kind!r} from the recorder")
    return False


if __name__ == "__main__":
    sys.exit(main())
