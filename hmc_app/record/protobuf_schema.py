"""The protobuf form of the per-tick channels: message types, the schema stored in a file,
and a decoder that turns a channel's messages into arrays in one call.

Messages (package ``hmc``, proto2 syntax so that every field set is written, zero
included; repeated numbers are packed; the file's schema record is a serialized
``google.protobuf.FileDescriptorSet`` naming the message, as MCAP's protobuf profile and
Foxglove expect):

==================  ===============================================================  =====
message             fields (number: name type)                                       rate
==================  ===============================================================  =====
hmc.RobotState      1 time double; 2 q, 3 dq, 4 tau, 5 imu_quat, 6 imu_gyro,          500 Hz
                    7 imu_acc, 8 motor_temperature: repeated float
hmc.MotorCommand    1 time double; 2 q_d, 3 dq_d, 4 kp, 5 kd, 6 tau_ff: repeated      500 Hz
                    float
hmc.ControlStatus   1 time double; 2 tick int64; 3 weights hmc.BlendWeights;          500 Hz
                    4 mode string; 5 modality int32
hmc.BlendWeights    one double per expert, numbered in `EXPERTS` order from 1          -
hmc.PalmWrenches    1 time double; 2 left, 3 right: repeated float (6 each)           500 Hz
hmc.PalmForces      1 time double; 2 left, 3 right: repeated float (3 each)           500 Hz
hmc.SceneState      1 time double; 2 qpos: repeated double                            50 Hz
==================  ===============================================================  =====

Units and meanings are those of `hmc_app.record.schema`. Precision: what the robot reports
and is sent (state, motor command) and the palm wrenches are float32, the precision the
Unitree SDK2's LowState and LowCmd carry them in; times, blend weights and the scene's
qpos (which poses a replay exactly) are float64.

Decoding (`decode_channel`): protobuf merges concatenated messages, appending repeated
fields and merging singular sub-messages field by field. Parsed as a twin type in which
every scalar is repeated (the same field numbers; a parser accepts a packed and an
unpacked repeated field alike), the concatenation of a channel's N messages gives each
field's N values at once, in C. A count that does not match (a message that lacks a field
or changes an array's length) falls back to one message at a time, which names it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

from hmc_app.vocabulary import EXPERTS

__all__ = ["MESSAGES", "PACKAGE", "ProtobufField", "descriptor_set", "message_class", "decode_channel"]

PACKAGE = "hmc"
_FILE = "hmc/episode.proto"
_WEIGHTS = "BlendWeights"

_F = descriptor_pb2.FieldDescriptorProto
_TYPES = {"double": _F.TYPE_DOUBLE, "float": _F.TYPE_FLOAT, "int64": _F.TYPE_INT64, "int32": _F.TYPE_INT32}
_TYPES["string"] = _F.TYPE_STRING


@dataclass(frozen=True)
class ProtobufField:
    """One field: name, protobuf scalar type ('double', 'float', 'int64', 'int32', 'string')
    or 'weights' (an hmc.BlendWeights), and whether it is an array (repeated, packed)."""

    name: str
    kind: str
    array: bool = False


def _fields(scalars: str, floats: str = "", doubles: str = "") -> tuple[ProtobufField, ...]:
    out = [ProtobufField(n, kind) for n, kind in (s.split(":") for s in scalars.split())]
    out += [ProtobufField(n, "float", True) for n in floats.split()]
    out += [ProtobufField(n, "double", True) for n in doubles.split()]
    return tuple(out)


#: message name (without the package) -> its fields, numbered from 1 in this order.
MESSAGES: dict[str, tuple[ProtobufField, ...]] = {
    "RobotState": _fields("time:double", "q dq tau imu_quat imu_gyro imu_acc motor_temperature"),
    "MotorCommand": _fields("time:double", "q_d dq_d kp kd tau_ff"),
    "ControlStatus": _fields("time:double tick:int64 weights:weights mode:string modality:int32"),
    "PalmWrenches": _fields("time:double", "left right"),
    "PalmForces": _fields("time:double", "left right"),
    "SceneState": _fields("time:double", doubles="qpos"),
}


def _file(batch: bool) -> descriptor_pb2.FileDescriptorProto:
    """The message file; `batch`: the decoding twin, every scalar repeated."""
    f = descriptor_pb2.FileDescriptorProto(name=_FILE, package=PACKAGE, syntax="proto2")
    weights = f.message_type.add(name=_WEIGHTS)
    for number, expert in enumerate(EXPERTS, 1):
        label = _F.LABEL_REPEATED if batch else _F.LABEL_OPTIONAL
        weights.field.add(name=expert, number=number, type=_F.TYPE_DOUBLE, label=label)
    for name, fields in MESSAGES.items():
        m = f.message_type.add(name=name)
        for number, fd in enumerate(fields, 1):
            field = m.field.add(name=fd.name, number=number)
            if fd.kind == "weights":
                field.type, field.type_name, field.label = _F.TYPE_MESSAGE, f".{PACKAGE}.{_WEIGHTS}", _F.LABEL_OPTIONAL
                continue
            field.type = _TYPES[fd.kind]
            field.label = _F.LABEL_REPEATED if (fd.array or batch) else _F.LABEL_OPTIONAL
            if fd.array:
                field.options.packed = True
    return f


def descriptor_set() -> bytes:
    """The schema data of every protobuf channel: a serialized FileDescriptorSet."""
    return descriptor_pb2.FileDescriptorSet(file=[_file(batch=False)]).SerializeToString()


@cache
def _pool(batch: bool) -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(_file(batch))
    return pool


@cache
def message_class(name: str, batch: bool = False) -> Any:
    """The message class of `name` ('RobotState' or 'hmc.RobotState'); `batch`: its twin."""
    short = name.removeprefix(f"{PACKAGE}.")
    return message_factory.GetMessageClass(_pool(batch).FindMessageTypeByName(f"{PACKAGE}.{short}"))


def _columns(name: str, msg: Any, n: int, per_message: dict[str, int]) -> dict[str, np.ndarray] | None:
    """The batch-parsed `msg` of `n` messages as arrays, or None when a count is off."""
    out: dict[str, np.ndarray] = {}
    for fd in MESSAGES[name]:
        if fd.kind == "weights":
            w = getattr(msg, fd.name)
            cols = [np.array(getattr(w, e), dtype=float) for e in EXPERTS]
            if any(len(c) != n for c in cols):
                return None
            out[fd.name] = np.stack(cols, axis=1) if n else np.zeros((0, len(EXPERTS)))
            continue
        values = getattr(msg, fd.name)
        if fd.kind == "string":
            arr = np.array(list(values), dtype=str)
        else:
            arr = np.array(values, dtype=int if fd.kind.startswith("int") else float)
        k = per_message.get(fd.name, 1)
        if len(arr) != n * k:
            return None
        out[fd.name] = arr.reshape(n, k) if fd.array else arr
    return out


def _sizes(name: str, first: Any) -> dict[str, int]:
    return {fd.name: len(getattr(first, fd.name)) for fd in MESSAGES[name] if fd.array}


def decode_channel(name: str, payloads: list[bytes]) -> dict[str, np.ndarray]:
    """The fields of a channel's messages (`name` its message type) as arrays, first axis
    the message: arrays (N, k), numbers (N,), strings (N,), weights (N, len(EXPERTS)).
    Raises ValueError naming the message that cannot be decoded or changes an array's
    length."""
    name = name.removeprefix(f"{PACKAGE}.")
    n = len(payloads)
    if n == 0:
        return {fd.name: np.zeros((0, len(EXPERTS)) if fd.kind == "weights" else 0) for fd in MESSAGES[name]}
    single = message_class(name)
    try:
        first = single.FromString(payloads[0])
        batch = message_class(name, batch=True).FromString(b"".join(payloads))
        out = _columns(name, batch, n, _sizes(name, first))
    except DecodeError:
        out = None
    if out is not None:
        return out
    sizes: dict[str, int] | None = None
    for i, raw in enumerate(payloads):  # find the message at fault
        try:
            msg = single.FromString(raw)
        except DecodeError as exc:
            raise ValueError(f"message {i} is not a valid {PACKAGE}.{name} ({exc})") from None
        missing = [fd.name for fd in MESSAGES[name] if not fd.array and not msg.HasField(fd.name)]
        missing += [
            f"{fd.name}.{e}"
            for fd in MESSAGES[name]
            if fd.kind == "weights" and msg.HasField(fd.name)
            for e in EXPERTS
            if not getattr(msg, fd.name).HasField(e)
        ]
        if missing:
            raise ValueError(f"message {i} has no {', '.join(missing)}")
        s = _sizes(name, msg)
        if sizes is not None and s != sizes:
            changed = [k for k in s if s[k] != sizes[k]]
            raise ValueError(
                f"field {changed[0]!r} changes length at message {i} ({sizes[changed[0]]} -> {s[changed[0]]})"
            )
        sizes = s
    raise ValueError(f"the messages do not decode as {PACKAGE}.{name}")
