"""The names every layer shares: experts, tasks, variations, hands and palm sites.

One list each, in the order every vector and table uses (the blend weights g, the
per-hand arrays, the task tables). This module imports nothing but the standard library,
so the recorder's writer process, the CLI's argument parser and the numpy-only dataset
layout can all use it without loading MuJoCo, the controller or torch. Adding an expert or
a task starts here; the `Literal` types let the type checker hold every other use to it.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Final, Literal, get_args

from hmc_app.errors import ConfigError

__all__ = [
    "ExpertName",
    "EXPERTS",
    "TaskName",
    "TASK_NAMES",
    "Variation",
    "VARIATIONS",
    "Hand",
    "HANDS",
    "PALM_SITES",
    "ExpertKind",
    "EXPERT_KINDS",
    "PalmWrenchSolve",
    "observer_gain",
    "PALM_WRENCH_SOLVES",
    "DEFAULT_PALM_WRENCH_SOLVE",
    "UNNAMED_PALM_WRENCH_SOLVE",
    "UNNAMED_OBSERVER_GAIN",
    "PalmEstimate",
    "UNNAMED_ESTIMATE",
]

#: An expert controller of the HMC-Controller (the paper's four modalities).
ExpertName = Literal["position", "joint_impedance", "cartesian_impedance", "hybrid"]
#: Expert order of the weight vector g, the router's output and the modality ids.
EXPERTS: Final[tuple[ExpertName, ...]] = get_args(ExpertName)

#: A task scene of the paper's experiments.
TaskName = Literal["wipe_table", "lift_bottle", "open_drawer"]
#: Task order of the tables and the default task lists.
TASK_NAMES: Final[tuple[TaskName, ...]] = get_args(TaskName)

#: A set of task variations: "seen" (the training distribution) or "unseen" (held out).
Variation = Literal["seen", "unseen"]
VARIATIONS: Final[tuple[Variation, ...]] = get_args(Variation)

#: A hand of the robot.
Hand = Literal["left", "right"]
#: Hand order of every per-hand array (targets, wrenches, forces, poses).
HANDS: Final[tuple[Hand, ...]] = get_args(Hand)
#: The MuJoCo / pinocchio site at each palm's contact centre, in `HANDS` order.
PALM_SITES: Final[tuple[str, str]] = ("left_palm", "right_palm")

#: What a scripted demonstration uses: "position" (the position expert throughout), "multi"
#: (experts switched by phase) or "compliant" (one soft Cartesian impedance throughout).
ExpertKind = Literal["position", "multi", "compliant"]
EXPERT_KINDS: Final[tuple[ExpertKind, ...]] = get_args(ExpertKind)

#: How the controller turns its observer's joint residuals into palm wrenches: "arm" (each
#: palm from its own arm's 7 torques) or "joint" (both palms from all 17, the waist's
#: included); see `hmc_app.control.force_estimator`. It defines what the recorded estimate
#: and a policy's proprioception mean.
PalmWrenchSolve = Literal["arm", "joint"]
PALM_WRENCH_SOLVES: Final[tuple[PalmWrenchSolve, ...]] = get_args(PalmWrenchSolve)
#: The controller's solve unless configured otherwise (`MetaControllerConfig.palm_wrench_solve`).
DEFAULT_PALM_WRENCH_SOLVE: Final[PalmWrenchSolve] = "joint"
#: The solve of a recording, dataset or checkpoint that does not name one: made before the
#: joint solve existed, when the arm-only solve was the only one.
UNNAMED_PALM_WRENCH_SOLVE: Final[PalmWrenchSolve] = "arm"
#: The momentum observer's gain K_o [1/s] of a recording, dataset or checkpoint that does not
#: name one: made when 40 1/s was the controller's only gain. With the solve it defines what
#: the recorded estimate means (the observer low-passes the contact torque at K_o).
UNNAMED_OBSERVER_GAIN: Final[float] = 40.0


def observer_gain(gain: object) -> float:
    """A momentum observer's gain K_o [1/s] as a float: a finite positive number, else
    `ConfigError` (a bool is not a number here)."""
    if isinstance(gain, bool) or not isinstance(gain, numbers.Real) or not 0 < float(gain) < float("inf"):
        raise ConfigError(f"observer_gain must be a positive number [1/s], got {gain!r}")
    return float(gain)


@dataclass(frozen=True)
class PalmEstimate:
    """What a recorded or read palm-wrench estimate means: the solve that turns the joint
    residual into palm wrenches and the momentum observer's gain K_o [1/s] that low-passes
    the contact torque. Recordings, datasets, checkpoints and the controller carry it as
    one value; two estimates are the same proprioception only when both parts agree."""

    solve: PalmWrenchSolve
    observer_gain: float

    def __post_init__(self) -> None:
        if self.solve not in PALM_WRENCH_SOLVES:
            raise ConfigError(f"palm_wrench_solve must be one of {', '.join(PALM_WRENCH_SOLVES)}, got {self.solve!r}")
        observer_gain(self.observer_gain)

    def __str__(self) -> str:
        return f"the {self.solve!r} solve at {self.observer_gain:g} 1/s"


#: The estimate of a recording, dataset or checkpoint that names neither part.
UNNAMED_ESTIMATE: Final[PalmEstimate] = PalmEstimate(UNNAMED_PALM_WRENCH_SOLVE, UNNAMED_OBSERVER_GAIN)
