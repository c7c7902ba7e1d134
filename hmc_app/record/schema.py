"""The episode file format: channel names, schemas and the schema version.

One MCAP file per episode (profile ``hmc``). The per-tick channels (``/robot/state``,
``/robot/motor_command``, ``/control/status``, ``/control/palm_wrench_estimate``,
``/truth/palm_force``) and ``/truth/scene`` are protobuf (``message_encoding``
``protobuf``, the schema a FileDescriptorSet: `hmc_app.record.protobuf_schema`); the
others are JSON (``message_encoding`` ``json``) described by a JSON Schema
(``schema_encoding`` ``jsonschema``). Foxglove opens both and plots any field (for example
``/control/status.weights.hybrid`` or ``/truth/palm_force.left[2]``). The JSON Schemas below
describe the protobuf channels' fields too (names, units; the same fields in both
encodings). Images, poses and transforms use Foxglove's published schemas
(``foxglove.CompressedImage``: JPEG, base64 in JSON, as Foxglove's JSON encoding of bytes
fields expects; ``foxglove.PosesInFrame``; ``foxglove.FrameTransforms``), so Foxglove's
Image and 3D panels show them; each such message carries one extra field, ``time`` (the
published schemas allow additional properties).

Times: every message carries ``time``, the robot time [s] since the episode began
(`RobotState.time`, exactly as recorded). The MCAP log time is
``start_time_ns + round(time * 1e9)`` where ``start_time_ns`` (wall clock at the start of
the recording, in ``hmc.episode``) makes the file show real dates in Foxglove.

Rates (a ControlSession ticks at 500 Hz):

=============================  ======================  =====================================
channel                        schema                  rate
=============================  ======================  =====================================
/robot/state                   hmc.RobotState          every tick (500 Hz)
/robot/motor_command           hmc.MotorCommand        every tick
/control/status                hmc.ControlStatus       every tick (filtered weights, mode,
                                                       the operator's modality id)
/control/palm_wrench_estimate  hmc.PalmWrenches        every tick (sensorless estimate)
/truth/palm_force              hmc.PalmForces          every tick (simulator ground truth)
/operator/command              hmc.OperatorCommand     when a new command takes effect
/operator/palm_targets         foxglove.PosesInFrame   with every command: the palm pose
                                                       targets (left, right) in frame
                                                       ``pelvis``
/operator/profiles             hmc.ExpertProfiles      when the profile values change
/operator/whole_body           hmc.WholeBodyCommand    when the whole-body command changes
/operator/events               hmc.OperatorEvent       as they happen (`EpisodeRecorder.event`)
/task/status                   hmc.TaskStatus          when the session samples it
                                                       (every `status_every` ticks)
/camera/head/compressed        foxglove.CompressedImage  every image the session renders
                                                       (500 / `camera_every` Hz), JPEG
/tf                            foxglove.FrameTransforms  every `TF_EVERY`-th tick (50 Hz):
                                                       ``world`` -> ``pelvis``, the IMU
                                                       orientation (rotation only: the
                                                       robot does not measure its position)
/truth/scene                   hmc.SceneState          every `SCENE_EVERY`-th tick of the
                                                       session (50 Hz): the simulator's
                                                       whole qpos (ground truth), which
                                                       poses the scene on replay
=============================  ======================  =====================================

Poses. A rotation is stored as a unit quaternion (x, y, z, w; w >= 0), as Foxglove's
``foxglove.Quaternion``; `read_episode` turns the palm targets back into
``command.palm_position`` (N, 2, 3) and ``command.palm_rotation`` (N, 2, 3, 3) (the rotation
matrix of the stored quaternion: equal to the commanded rotation to about 1e-15). ``/tf``
repeats ``/robot/state.imu_quat`` for Foxglove's 3D panel; readers use the state message.

Metadata records: ``hmc.episode`` (written first, so it survives a crash: schema version,
software version, task, variation, seed, robot description hash, joints, experts, start
time, user fields) and ``hmc.result`` (written by `EpisodeRecorder.close`: success, stage
flags, tick count, duration). A file without ``hmc.result`` and without the MCAP footer was
not closed cleanly; its complete chunks still read back.

`SCHEMA_VERSION` goes up whenever a message layout changes incompatibly; readers refuse
versions they do not know (`READABLE_VERSIONS`). Version 1 stored the palm targets as
plain arrays inside ``hmc.OperatorCommand`` (``palm_position``, ``palm_rotation`` (2, 3, 3))
and had neither ``/operator/palm_targets`` nor ``/tf``; version 2 moved them to
``foxglove.PosesInFrame``; version 3 made the per-tick channels and ``/truth/scene``
protobuf (a third of the size, read in a few milliseconds per robot-second; before, they
were JSON with the same fields). `read_episode` reads all three into the same `Episode`.
"""

from __future__ import annotations

import json
from typing import Any

from hmc_app.vocabulary import EXPERTS, HANDS

__all__ = [
    "SCHEMA_VERSION",
    "READABLE_VERSIONS",
    "TF_EVERY",
    "EXPERTS",
    "HANDS",
    "PROFILE",
    "CHANNELS",
    "REQUIRED_CHANNELS",
    "SCHEMAS",
    "EPISODE_METADATA",
    "RESULT_METADATA",
    "ChannelSpec",
    "schema_bytes",
    "schema_encoding",
]

#: Version of the message layouts below; stored in ``hmc.episode`` and in each channel's metadata.
SCHEMA_VERSION = 3
#: Versions `read_episode` and `check_recording` read (1: palm targets inside hmc.OperatorCommand;
#: 2: every channel JSON).
READABLE_VERSIONS: tuple[int, ...] = (1, 2, 3)
#: Ticks between ``/tf`` messages (the IMU orientation for Foxglove's 3D panel): 50 Hz.
TF_EVERY = 10
#: Frame ids of the pose channels.
PELVIS_FRAME = "pelvis"
WORLD_FRAME = "world"
#: MCAP header profile of episode files.
PROFILE = "hmc"
EPISODE_METADATA = "hmc.episode"
RESULT_METADATA = "hmc.result"

_NUM = {"type": "number"}
_TIME = {"type": "number", "description": "robot time since the episode began [s]"}


def _vec(n: int, description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": _NUM, "minItems": n, "maxItems": n}
    if description:
        out["description"] = description
    return out


def _mat(rows: int, cols: int, description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "array", "items": _vec(cols), "minItems": rows, "maxItems": rows}
    if description:
        out["description"] = description
    return out


def _obj(title: str, description: str, properties: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties) if required is None else required,
    }


_J = "per joint, in the channel's `joints` order"

ROBOT_STATE = _obj(
    "hmc.RobotState",
    "What the robot reported this tick (SDK2 LowState).",
    {
        "time": _TIME,
        "q": {"type": "array", "items": _NUM, "description": f"joint angle [rad], {_J}"},
        "dq": {"type": "array", "items": _NUM, "description": f"joint velocity [rad/s], {_J}"},
        "tau": {"type": "array", "items": _NUM, "description": f"applied joint torque after clamping [N m], {_J}"},
        "imu_quat": _vec(4, "pelvis orientation (w, x, y, z), gravity-aligned frame"),
        "imu_gyro": _vec(3, "pelvis angular velocity in the pelvis frame [rad/s]"),
        "imu_acc": _vec(3, "pelvis accelerometer, specific force a - g in the pelvis frame [m/s^2]"),
        "motor_temperature": {"type": "array", "items": _NUM, "description": f"winding temperature [deg C], {_J}"},
    },
    # imu_acc is absent from recordings made before it was recorded
    required=["time", "q", "dq", "tau", "imu_quat", "imu_gyro", "motor_temperature"],
)

MOTOR_COMMAND = _obj(
    "hmc.MotorCommand",
    "What was sent to the motors this tick; the driver evaluates tau = kp (q_d - q) + kd (dq_d - dq) + tau_ff.",
    {
        "time": _TIME,
        "q_d": {"type": "array", "items": _NUM, "description": f"[rad], {_J}"},
        "dq_d": {"type": "array", "items": _NUM, "description": f"[rad/s], {_J}"},
        "kp": {"type": "array", "items": _NUM, "description": f"[N m/rad], {_J}"},
        "kd": {"type": "array", "items": _NUM, "description": f"[N m s/rad], {_J}"},
        "tau_ff": {"type": "array", "items": _NUM, "description": f"[N m], {_J}"},
    },
)

_WEIGHTS = {
    "type": "object",
    "description": "blend weights g per expert (on the simplex)",
    "properties": {e: _NUM for e in EXPERTS},
    "required": list(EXPERTS),
}

CONTROL_STATUS = _obj(
    "hmc.ControlStatus",
    "The HMC-Controller this tick.",
    {
        "time": _TIME,
        "tick": {"type": "integer", "description": "control tick index"},
        "weights": _WEIGHTS | {"description": "the controller's filtered blend weights in use"},
        "mode": {"type": "string", "description": "'hold', 'active', 'damping: watchdog' or 'damping: e-stop'"},
        "modality": {
            "type": "integer",
            "description": "the expert the operator chose (index into the episode's "
            "`experts`), -1 before the first command",
        },
    },
)

PALM_WRENCHES = _obj(
    "hmc.PalmWrenches",
    "Sensorless estimate (momentum observer) of the environment's wrench on "
    "each palm: force [N] then moment [N m], pelvis axes.",
    {
        "time": _TIME,
        "left": _vec(6, "fx, fy, fz [N], mx, my, mz [N m]"),
        "right": _vec(6, "fx, fy, fz [N], mx, my, mz [N m]"),
    },
)

SCENE_STATE = _obj(
    "hmc.SceneState",
    "GROUND TRUTH from the simulator (not available on a real robot): the scene's whole "
    "MuJoCo joint state qpos in the model's order (the robot's floating base x, y, z [m] and "
    "quaternion w, x, y, z, every joint [rad], the task objects' joints), for posing the "
    "recorded scene on replay (`hmc replay`); the scene is rebuilt from the episode's task, "
    "variation and seed (checked against scene_sha256).",
    {"time": _TIME, "qpos": {"type": "array", "items": _NUM}},
)

PALM_FORCES = _obj(
    "hmc.PalmForces",
    "GROUND TRUTH from the simulator (not available on a real robot): total "
    "contact force [N] on each hand, world frame.",
    {
        "time": _TIME,
        "left": _vec(3, "fx, fy, fz [N]"),
        "right": _vec(3, "fx, fy, fz [N]"),
    },
)

OPERATOR_COMMAND = _obj(
    "hmc.OperatorCommand",
    "An operator command as it took effect: targets shared by the "
    "experts, commanded blend weights and the chosen modality. The palm pose targets are on "
    "/operator/palm_targets (foxglove.PosesInFrame), written at the same time.",
    {
        "time": _TIME,
        "modality": {"type": "integer", "description": "index into the episode's `experts`"},
        "modality_name": {"type": "string"},
        "weights": _WEIGHTS | {"description": "commanded blend weights (before the controller's filter)"},
        "q_d": {"type": "array", "items": _NUM, "description": "joint targets [rad], upper-body joint order"},
        "dq_d": {"type": "array", "items": _NUM, "description": "joint velocity targets [rad/s]"},
        "palm_velocity": _mat(2, 6, "per hand palm velocity target (linear [m/s], angular [rad/s])"),
    },
)

EXPERT_PROFILES = _obj(
    "hmc.ExpertProfiles",
    "Every expert's profile (ExpertProfiles.gains()): per expert a map "
    "from gain name to a number or nested array (see the control package for units).",
    {
        "time": _TIME,
        **{e: {"type": "object", "additionalProperties": True} for e in EXPERTS},
    },
)

WHOLE_BODY_COMMAND = _obj(
    "hmc.WholeBodyCommand",
    "Lower-body command in force.",
    {
        "time": _TIME,
        "vx": {"type": "number", "description": "[m/s], pelvis heading frame"},
        "vy": {"type": "number", "description": "[m/s], pelvis heading frame"},
        "yaw_rate": {"type": "number", "description": "[rad/s]"},
        "base_height": {"type": "number", "description": "pelvis height above the floor [m]"},
        "waist_roll": {"type": "number", "description": "[rad]"},
        "waist_pitch": {"type": "number", "description": "[rad], > 0 leans forward"},
        "waist_yaw": {"type": "number", "description": "[rad]"},
    },
)

OPERATOR_EVENT = _obj(
    "hmc.OperatorEvent",
    "Something the operator did (mode switch, slider change, e-stop, ...).",
    {
        "time": _TIME,
        "kind": {"type": "string", "description": "e.g. 'mode', 'slider', 'estop', 'release', 'note'"},
        "data": {"type": "object", "additionalProperties": True, "description": "event-specific values"},
    },
)

TASK_STATUS = _obj(
    "hmc.TaskStatus",
    "GROUND TRUTH task status from the simulator's success checker.",
    {
        "time": _TIME,
        "success": {"type": "boolean"},
        "failure": {"type": ["string", "null"]},
        "timed_out": {"type": "boolean"},
        "stages": {"type": "object", "additionalProperties": {"type": "boolean"}},
        "metrics": {"type": "object", "additionalProperties": {"type": "number"}},
    },
)

#: Foxglove's published foxglove.CompressedImage schema, JSON form (bytes as base64).
COMPRESSED_IMAGE = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "description": "Timestamp of image",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for the image. The origin of the frame is the "
            "optical center of the camera. +x points to the right in the image, +y points down, and +z points "
            "into the plane of the image.",
        },
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format (jpeg, png, webp)"},
        "time": {"type": "number", "description": "hmc addition: robot time since the episode began [s]"},
    },
}


_FOX_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}


def _fox_vector3(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            "x": {"type": "number", "description": "x coordinate length"},
            "y": {"type": "number", "description": "y coordinate length"},
            "z": {"type": "number", "description": "z coordinate length"},
        },
        "required": ["x", "y", "z"],
    }


def _fox_quaternion(description: str) -> dict[str, Any]:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {k: {"type": "number", "description": f"{k} value"} for k in ("x", "y", "z", "w")},
        "required": ["x", "y", "z", "w"],
    }


_HMC_TIME = {"type": "number", "description": "hmc addition: robot time since the episode began [s]"}

#: Foxglove's published foxglove.PosesInFrame schema (JSON form) plus the hmc ``time`` field.
POSES_IN_FRAME = {
    "title": "foxglove.PosesInFrame",
    "description": "An array of timestamped poses for an object or reference frame in 3D space (hmc: the palm "
    "pose targets, left then right, in the pelvis frame)",
    "type": "object",
    "properties": {
        "timestamp": _FOX_TIME | {"description": "Timestamp of pose"},
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "poses": {
            "type": "array",
            "description": "Poses in 3D space",
            "items": {
                "title": "foxglove.Pose",
                "description": "A position and orientation for an object or reference frame in 3D space",
                "type": "object",
                "properties": {
                    "position": _fox_vector3("Point denoting position in 3D space"),
                    "orientation": _fox_quaternion("Quaternion denoting orientation in 3D space"),
                },
                "required": ["position", "orientation"],
            },
        },
        "time": _HMC_TIME,
    },
    "required": ["timestamp", "frame_id", "poses"],
}

#: Foxglove's published foxglove.FrameTransforms schema (JSON form) plus the hmc ``time`` field.
FRAME_TRANSFORMS = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages (hmc: world -> pelvis, the IMU orientation)",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "description": "Array of transforms",
            "items": {
                "title": "foxglove.FrameTransform",
                "description": "A transform between two reference frames in 3D space",
                "type": "object",
                "properties": {
                    "timestamp": _FOX_TIME | {"description": "Timestamp of transform"},
                    "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
                    "child_frame_id": {"type": "string", "description": "Name of the child frame"},
                    "translation": _fox_vector3("Translation component of the transform"),
                    "rotation": _fox_quaternion("Rotation component of the transform"),
                },
                "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
            },
        },
        "time": _HMC_TIME,
    },
    "required": ["transforms"],
}


class ChannelSpec:
    """A channel: topic, schema name, JSON schema (its fields) and message encoding
    ('json', or 'protobuf' for the message type of the same name in `protobuf_schema`)."""

    __slots__ = ("topic", "schema_name", "schema", "encoding")

    def __init__(self, topic: str, schema: dict[str, Any], encoding: str = "json") -> None:
        self.topic = topic
        self.schema_name = schema["title"]
        self.schema = schema
        self.encoding = encoding


STATE = "/robot/state"
MOTOR = "/robot/motor_command"
STATUS = "/control/status"
WRENCH = "/control/palm_wrench_estimate"
TRUTH_FORCE = "/truth/palm_force"
COMMAND = "/operator/command"
PALM_TARGETS = "/operator/palm_targets"
PROFILES = "/operator/profiles"
WHOLE_BODY = "/operator/whole_body"
EVENTS = "/operator/events"
TASK = "/task/status"
IMAGE = "/camera/head/compressed"
TF = "/tf"
SCENE = "/truth/scene"

#: topic -> ChannelSpec, in registration order.
CHANNELS: dict[str, ChannelSpec] = {
    c.topic: c
    for c in (
        ChannelSpec(STATE, ROBOT_STATE, "protobuf"),
        ChannelSpec(MOTOR, MOTOR_COMMAND, "protobuf"),
        ChannelSpec(STATUS, CONTROL_STATUS, "protobuf"),
        ChannelSpec(WRENCH, PALM_WRENCHES, "protobuf"),
        ChannelSpec(TRUTH_FORCE, PALM_FORCES, "protobuf"),
        ChannelSpec(COMMAND, OPERATOR_COMMAND),
        ChannelSpec(PALM_TARGETS, POSES_IN_FRAME),
        ChannelSpec(PROFILES, EXPERT_PROFILES),
        ChannelSpec(WHOLE_BODY, WHOLE_BODY_COMMAND),
        ChannelSpec(EVENTS, OPERATOR_EVENT),
        ChannelSpec(TASK, TASK_STATUS),
        ChannelSpec(IMAGE, COMPRESSED_IMAGE),
        ChannelSpec(TF, FRAME_TRANSFORMS),
        ChannelSpec(SCENE, SCENE_STATE, "protobuf"),
    )
}

#: Channels every episode has (one message per control tick).
REQUIRED_CHANNELS: tuple[str, ...] = (STATE, MOTOR, STATUS, WRENCH, TRUTH_FORCE)

SCHEMAS: dict[str, dict[str, Any]] = {c.schema_name: c.schema for c in CHANNELS.values()}


def schema_encoding(spec: ChannelSpec) -> str:
    """The MCAP schema encoding of `spec`'s channel."""
    return "protobuf" if spec.encoding == "protobuf" else "jsonschema"


def schema_bytes(spec: ChannelSpec) -> bytes:
    """The schema record's data: the FileDescriptorSet of a protobuf channel, the compact
    JSON Schema of a JSON one."""
    if spec.encoding == "protobuf":
        from hmc_app.record.protobuf_schema import descriptor_set

        return descriptor_set()
    return json.dumps(spec.schema, separators=(",", ":")).encode()
