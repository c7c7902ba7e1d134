"""The unified action vector: one flat float vector per step for every expert.

The paper's action a_t is "unified across different controllers, including all potential
values such as end-effector pose and attributes (impedance stiffness, force vectors)", with
zero-padding "for irrelevant controller attributes". `ACTION_LAYOUT` fixes the order, size
and meaning of every field; a mask of the same length says which entries of a step apply.

Each field belongs to a group:

``shared``
    targets every expert uses (palm pose targets drive the Cartesian and hybrid experts and,
    through IK, the joint targets; the joint targets drive the position and joint-impedance
    experts and the null-space posture of the others). Always valid.
``position``, ``joint_impedance``, ``cartesian_impedance``, ``hybrid``
    that expert's profile values. Valid at a step only when the expert applies (its
    commanded blend weight is above zero, or it is the operator's modality); otherwise the
    entries are zero and masked out.
``router``
    the commanded blend weights g (on the simplex, `EXPERTS` order): the router's belief.
``whole_body``
    the lower-body commands (always valid).

Rotations are stored in the continuous 6-D form of Zhou et al. (CVPR 2019): the first two
columns of the rotation matrix, ``[R[:, 0], R[:, 1]]``; `rotation_from_6d` maps back with
Gram-Schmidt. All frames are the pelvis frame the controller uses.

Profile values not in the action (the Cartesian/hybrid null-space and waist gains, the
hybrid force-loop scalars, dq_d and palm velocity targets) are left at the experts' defaults
by a policy; they are recorded in the MCAP files for anyone who needs them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmc_app.geometry import rotation_from_6d, rotation_to_6d
from hmc_app.vocabulary import EXPERTS

__all__ = [
    "EXPERTS",
    "GROUPS",
    "ActionField",
    "ActionLayout",
    "ACTION_LAYOUT",
    "WHOLE_BODY_FIELDS",
    "rotation_to_6d",
    "rotation_from_6d",
]

GROUPS: tuple[str, ...] = ("shared",) + EXPERTS + ("router", "whole_body")
#: The whole-body command, in this order (`hmc_app.sim.whole_body.WholeBodyCommand`).
WHOLE_BODY_FIELDS: tuple[str, ...] = ("vx", "vy", "yaw_rate", "base_height", "waist_roll", "waist_pitch", "waist_yaw")

_NJ = 17  # upper-body joints: waist (yaw, roll, pitch), left arm (7), right arm (7)


@dataclass(frozen=True)
class ActionField:
    """One field of the unified action: `name`, `group` (see `GROUPS`), `shape` of the
    value (the flat size is the product), `offset` into the vector, `unit` and a
    `source`: the MCAP field it comes from."""

    name: str
    group: str
    shape: tuple[int, ...]
    offset: int
    unit: str
    source: str
    description: str

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def slice(self) -> slice:
        return slice(self.offset, self.offset + self.size)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "group": self.group,
            "shape": list(self.shape),
            "offset": self.offset,
            "size": self.size,
            "unit": self.unit,
            "source": self.source,
            "description": self.description,
        }


class ActionLayout:
    """Names, offsets and sizes of the unified action vector, and its masks.

    `layout[name]` is an `ActionField`; `layout.size` the vector length; `mask(applies)`
    the (A,) float mask of a step given which experts apply; `split(vector)` the named,
    reshaped fields of a vector (or of a batch, leading axes kept)."""

    def __init__(self, spec: list[tuple[str, str, tuple[int, ...], str, str, str]]) -> None:
        fields, offset = [], 0
        for name, group, shape, unit, source, description in spec:
            if group not in GROUPS:
                raise ValueError(f"unknown action group {group!r}")
            f = ActionField(name, group, tuple(shape), offset, unit, source, description)
            fields.append(f)
            offset += f.size
        self.fields: tuple[ActionField, ...] = tuple(fields)
        self.size = offset
        self._by_name = {f.name: f for f in fields}
        if len(self._by_name) != len(fields):
            raise ValueError("duplicate action field names")

    def __getitem__(self, name: str) -> ActionField:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no action field {name!r}; fields: {', '.join(self._by_name)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __iter__(self):
        return iter(self.fields)

    def __len__(self) -> int:
        return len(self.fields)

    @property
    def names(self) -> list[str]:
        return [f.name for f in self.fields]

    def group_mask(self, group: str) -> np.ndarray:
        """(A,) bool: the entries of one group."""
        if group not in GROUPS:
            raise KeyError(f"unknown action group {group!r}; groups: {', '.join(GROUPS)}")
        m = np.zeros(self.size, dtype=bool)
        for f in self.fields:
            if f.group == group:
                m[f.slice] = True
        return m

    def head_mask(self, expert: str) -> np.ndarray:
        """(A,) bool: what one expert head predicts (the paper: "EE pose and
        modality-specific parameters"): the shared targets plus that expert's profile."""
        return self.group_mask("shared") | self.group_mask(expert)

    def mask(self, applies, *, router: bool = True) -> np.ndarray:
        """(A,) float32 mask of a step: shared and whole-body entries are 1, each expert's
        profile entries are 1 where `applies[i]` (bool per expert, `EXPERTS` order), the
        weights are 1 if `router`. Vectorised: `applies` (..., 4) gives (..., A)."""
        applies = np.asarray(applies, dtype=bool)
        out = np.zeros(applies.shape[:-1] + (self.size,), dtype=np.float32)
        out[..., self.group_mask("shared") | self.group_mask("whole_body")] = 1.0
        if router:
            out[..., self.group_mask("router")] = 1.0
        for i, e in enumerate(EXPERTS):
            out[..., self.group_mask(e)] = applies[..., i : i + 1].astype(np.float32)
        return out

    def split(self, vector: np.ndarray) -> dict[str, np.ndarray]:
        """Named fields of `vector` (..., A), each reshaped to (..., *shape); views."""
        v = np.asarray(vector)
        if v.shape[-1] != self.size:
            raise ValueError(f"action vector has {v.shape[-1]} entries, the layout {self.size}")
        return {f.name: v[..., f.slice].reshape(v.shape[:-1] + f.shape) for f in self.fields}

    def join(self, values: dict[str, np.ndarray], *, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """The (..., A) vector from named fields; missing fields are zero."""
        unknown = set(values) - set(self._by_name)
        if unknown:
            raise KeyError(f"no action field(s) {', '.join(sorted(unknown))}")
        out = np.zeros(tuple(batch_shape) + (self.size,), dtype=np.float32)
        for name, value in values.items():
            f = self._by_name[name]
            out[..., f.slice] = np.asarray(value, dtype=np.float32).reshape(tuple(batch_shape) + (f.size,))
        return out

    def to_json(self) -> list[dict]:
        return [f.as_dict() for f in self.fields]

    @classmethod
    def from_json(cls, fields: list[dict]) -> ActionLayout:
        layout = cls(
            [(f["name"], f["group"], tuple(f["shape"]), f["unit"], f["source"], f["description"]) for f in fields]
        )
        for f, d in zip(layout.fields, fields):
            if f.offset != d["offset"] or f.size != d["size"]:
                raise ValueError(f"action field {f.name}: offset/size in the file disagree with its shapes")
        return layout

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ActionLayout) and self.to_json() == other.to_json()

    def __repr__(self) -> str:
        return f"ActionLayout({len(self.fields)} fields, {self.size} entries)"


#: The layout every dataset of this version uses.
ACTION_LAYOUT = ActionLayout(
    [
        # name, group, shape, unit, MCAP source, description
        (
            "palm_position",
            "shared",
            (2, 3),
            "m",
            "/operator/command.palm_position",
            "palm position target per hand (left, right), pelvis frame",
        ),
        (
            "palm_rotation_6d",
            "shared",
            (2, 6),
            "-",
            "/operator/command.palm_rotation",
            "palm rotation target per hand, 6-D form [R[:,0], R[:,1]], pelvis frame",
        ),
        (
            "q_d",
            "shared",
            (_NJ,),
            "rad",
            "/operator/command.q_d",
            "upper-body joint targets (waist yaw/roll/pitch, left arm 7, right arm 7)",
        ),
        ("position.kp", "position", (_NJ,), "N m/rad", "/operator/profiles.position.kp", "position expert stiffness"),
        ("position.kd", "position", (_NJ,), "N m s/rad", "/operator/profiles.position.kd", "position expert damping"),
        (
            "joint_impedance.stiffness",
            "joint_impedance",
            (_NJ,),
            "N m/rad",
            "/operator/profiles.joint_impedance.stiffness",
            "joint impedance stiffness Kq",
        ),
        (
            "joint_impedance.damping",
            "joint_impedance",
            (_NJ,),
            "N m s/rad",
            "/operator/profiles.joint_impedance.damping",
            "joint impedance damping Dq",
        ),
        (
            "cartesian_impedance.stiffness",
            "cartesian_impedance",
            (2, 6),
            "N/m | N m/rad",
            "/operator/profiles.cartesian_impedance.stiffness",
            "Cartesian stiffness Kx per hand (translation, rotation)",
        ),
        (
            "cartesian_impedance.damping",
            "cartesian_impedance",
            (2, 6),
            "N s/m | N m s/rad",
            "/operator/profiles.cartesian_impedance.damping",
            "Cartesian damping Dx per hand",
        ),
        (
            "hybrid.task_frame_6d",
            "hybrid",
            (2, 6),
            "-",
            "/operator/profiles.hybrid.task_frame",
            "hybrid task frame per hand (6-D form), pelvis frame",
        ),
        (
            "hybrid.force_selection",
            "hybrid",
            (2, 3),
            "0|1",
            "/operator/profiles.hybrid.force_selection",
            "force-controlled task axes per hand (1: force, 0: position)",
        ),
        (
            "hybrid.force",
            "hybrid",
            (2, 3),
            "N",
            "/operator/profiles.hybrid.force",
            "force set-point per hand, task frame",
        ),
        (
            "hybrid.stiffness",
            "hybrid",
            (2, 6),
            "N/m | N m/rad",
            "/operator/profiles.hybrid.stiffness",
            "stiffness of the position-controlled axes and the rotation, per hand",
        ),
        (
            "hybrid.damping",
            "hybrid",
            (2, 6),
            "N s/m | N m s/rad",
            "/operator/profiles.hybrid.damping",
            "damping of the position-controlled axes and the rotation, per hand",
        ),
        (
            "weights",
            "router",
            (4,),
            "-",
            "/operator/command.weights",
            "commanded blend weights g (simplex; position, joint_impedance, cartesian_impedance, hybrid)",
        ),
        (
            "whole_body",
            "whole_body",
            (7,),
            "m/s, m/s, rad/s, m, rad, rad, rad",
            "/operator/whole_body",
            "vx, vy, yaw_rate, base_height, waist_roll, waist_pitch, waist_yaw",
        ),
    ]
)
