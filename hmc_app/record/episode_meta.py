"""Episode metadata: what an episode is (task, variation, seed, robot) and where it is stored."""

from __future__ import annotations

import hashlib
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.errors import HmcError

__all__ = [
    "RecordingError",
    "EpisodeMeta",
    "DEFAULT_RECORDINGS_DIR",
    "recording_path",
    "default_episode_name",
    "robot_description_hash",
    "scene_description_hash",
]

#: Where recordings land by default: `recordings/` at the repository root (git-ignored).
DEFAULT_RECORDINGS_DIR = Path(__file__).resolve().parents[2] / "recordings"

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
_SOURCES = ("teleop", "scripted", "policy", "other")


class RecordingError(HmcError):
    """A recording cannot be written or read (bad name, truncated or foreign file, unknown
    schema version, missing channel); the message names the file and the problem."""


def recording_path(name: str, folder: str | Path | None = None) -> Path:
    """The path of recording `name` inside `folder` (default `DEFAULT_RECORDINGS_DIR`).

    `name` must be a plain file name (letters, digits, '.', '_', '-'; no separators, no
    '..'), so nothing can be written outside the folder; '.mcap' is appended if missing."""
    name = str(name)
    if not _NAME.match(name) or ".." in name:
        raise RecordingError(
            f"invalid recording name {name!r}: use letters, digits, '.', '_' and '-' only "
            "(no folders), at most 128 characters"
        )
    if not name.endswith(".mcap"):
        name += ".mcap"
    base = Path(folder) if folder is not None else DEFAULT_RECORDINGS_DIR
    base = base.resolve()
    path = (base / name).resolve()
    if path.parent != base:
        raise RecordingError(f"invalid recording name {name!r}: it leaves the folder {base}")
    return path


def default_episode_name(task: str = "episode") -> str:
    """`<task>_<UTC date-time>_<ms>.mcap`, e.g. 'lift_bottle_20250101-120000_123.mcap'."""
    task = re.sub(r"[^A-Za-z0-9_-]", "_", task or "episode")[:64] or "episode"
    now = time.time()
    return f"{task}_{time.strftime('%Y%m%d-%H%M%S', time.gmtime(now))}_{int(now * 1000) % 1000:03d}.mcap"


def robot_description_hash(model) -> str:
    """sha256 of the robot's compiled description inside `model` (an MjModel): masses,
    inertias and body frames of the bodies under the pelvis, their joints' ranges, armature,
    damping and friction, the actuators' gains and limits, and the robot's geoms. It does
    not change with the task scene around the robot, only with the robot itself."""
    root = model.body("pelvis").id
    bodies = np.flatnonzero(model.body_rootid == root)
    joints = np.flatnonzero(np.isin(model.jnt_bodyid, bodies))
    dofs = np.flatnonzero(np.isin(model.dof_bodyid, bodies))
    geoms = np.flatnonzero(np.isin(model.geom_bodyid, bodies))
    h = hashlib.sha256()
    parts = [
        model.body_mass[bodies],
        model.body_inertia[bodies],
        model.body_pos[bodies],
        model.body_quat[bodies],
        model.body_ipos[bodies],
        model.body_iquat[bodies],
        model.jnt_range[joints],
        model.jnt_type[joints],
        model.dof_armature[dofs],
        model.dof_damping[dofs],
        model.dof_frictionloss[dofs],
        model.actuator_gainprm,
        model.actuator_ctrlrange,
        model.actuator_forcerange,
        model.actuator_trnid,
        model.geom_size[geoms],
        model.geom_type[geoms],
        model.geom_pos[geoms],
        model.geom_quat[geoms],
    ]
    for a in parts:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    names = [model.joint(int(j)).name for j in joints]
    h.update("\n".join(names).encode())
    return h.hexdigest()


def scene_description_hash(spec) -> str:
    """sha256 of the whole scene's MJCF (`MjSpec.to_xml()`): robot, task objects and their
    seeded variation."""
    return hashlib.sha256(spec.to_xml().encode()).hexdigest()


@dataclass
class EpisodeMeta:
    """What an episode is. task, variation, seed: the task scene; robot_sha256: see
    `robot_description_hash`; scene_sha256: see `scene_description_hash`; source: 'teleop',
    'scripted', 'policy' or 'other'; control_dt: control period [s]; camera_every: ticks
    between head-camera images (0: none); operator, notes: free text; extra: more
    string-valued fields stored as they are."""

    task: str = ""
    variation: str = ""
    seed: int = 0
    robot_sha256: str = ""
    scene_sha256: str = ""
    source: str = "teleop"
    control_dt: float = 0.002
    camera_every: int = 0
    operator: str = ""
    notes: str = ""
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.source not in _SOURCES:
            raise RecordingError(f"EpisodeMeta.source must be one of {', '.join(_SOURCES)}, got {self.source!r}")
        self.seed = int(self.seed)
        self.control_dt = float(self.control_dt)
        self.camera_every = int(self.camera_every)
        self.extra = {str(k): str(v) for k, v in self.extra.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EpisodeMeta:
        """Known keys become fields, the others go to `extra`."""
        known = {f for f in cls.__dataclass_fields__ if f != "extra"}
        extra = dict(data.get("extra", {}))
        kw = {}
        for k, v in data.items():
            if k in known:
                kw[k] = v
            elif k != "extra":
                extra[k] = v
        return cls(**kw, extra=extra)

    @classmethod
    def from_session(cls, session, **kw) -> EpisodeMeta:
        """Metadata of a `ControlSession`'s scene (task, variation, seed, hashes, rates), and
        how its controller estimates the palm wrenches it records (``palm_wrench_solve`` and
        ``observer_gain`` [1/s], in `extra`: what ``/control/palm_wrench_estimate`` means)."""
        sim = session.sim
        base = dict(
            task=sim.task.name,
            variation=getattr(sim.task, "variation", ""),
            seed=getattr(sim.task, "seed", 0),
            robot_sha256=robot_description_hash(sim.model),
            scene_sha256=scene_description_hash(sim.spec),
            control_dt=sim.control_dt,
            camera_every=session.camera_every,
            palm_wrench_solve=session.controller.config.palm_wrench_solve,
            observer_gain=session.controller.config.observer_gain,
        )
        base.update(kw)
        return cls.from_dict(base)

    def to_record(self) -> dict[str, str]:
        """As MCAP metadata (string values; `extra` keys are stored beside the fields)."""
        d = asdict(self)
        extra = d.pop("extra")
        out = {k: str(v) for k, v in d.items()}
        for k, v in extra.items():
            out.setdefault(k, v)
        return out
