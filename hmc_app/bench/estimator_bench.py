"""`hmc bench estimator`: the sensorless palm-force estimate against the simulator's contact
forces, in the contacts the tasks make.

For each task, scripted-expert kind, variation and seed, one scripted episode runs through
the same control session as teleoperation. On every control tick where a hand's true
contact force is above `CONTACT_FORCE` (3 N), the estimate (the environment's wrench on the
palm, pelvis axes, `TickRecord.palm_wrench_estimate`) is turned into world axes with the
IMU orientation and compared with the true force (world, `TickRecord.palm_force_truth`):

    relative error   e = |f_est - f_true| / |f_true|            (median and 90th percentile)
    normal error     e_n = |n . (f_est - f_true)|  [N]          (median), n the contact normal
                                                                (`Simulation.palm_contact_normals`)

with the smallest singular value of the 6 x 7 palm Jacobian over the arm (`HandKinematics`,
the conditioning of the wrench solve) beside them. The lag-free column compares the estimate
with the true force passed through the observer's own first-order low-pass,
f_lp += (1 - exp(-K_o dt)) (f_true - f_lp) every tick: what is left there is the contact
model's error, and the difference to the plain error is the observer's bandwidth (a force
that changes within its 1 / K_o, or a contact that bounces from tick to tick, is read as
its average). Where the hybrid expert presses (its
blend weight at least 0.99 and a force set-point on the hand), the true normal force
n . f_true is compared with the set-point's magnitude |S_f f_d|.

`solve` is the controller's `palm_wrench_solve` and `observer_gain` its K_o [1/s] for the
episodes (see `hmc_app.control.force_estimator`): the estimate measured is the one the
controller uses in that run, so the hybrid expert's force loop closes on it too.

Beside the errors, the self-contact column is the share of the contact ticks on which that
side's arm (shoulder to hand) presses on another part of the robot with more than
`CONTACT_FORCE` (the simulator's normal forces, summed): a load on the arm's joints that no
palm-wrench solve can tell from a palm force. The flagged column is what the robot itself
can know of that: the share of the contact ticks on which its own self-contact check
(`hmc_app.robot.self_contact`, the robot's collision model at the reported joint angles)
says the arm touches the body, the ticks on which the page labels the estimate unreliable;
the next column gives the errors over the ticks it does not flag.

The bias at rest: each task scene held in its initial posture (the page's starting posture)
for `REST_SECONDS` after `SETTLE_SECONDS`, median |f_est| per hand, nothing touching.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hmc_app.errors import ConfigError
from hmc_app.geometry import quaternion_wxyz_to_matrix
from hmc_app.vocabulary import (
    DEFAULT_PALM_WRENCH_SOLVE,
    EXPERTS,
    HANDS,
    PALM_WRENCH_SOLVES,
    TASK_NAMES,
    VARIATIONS,
    PalmWrenchSolve,
)

__all__ = [
    "EstimatorRow",
    "RestBias",
    "bench_estimator",
    "rest_bias",
    "format_estimator_bench",
    "CONTACT_FORCE",
    "SOLVES",
]

#: A hand is in contact on a tick where its true contact force exceeds this [N].
CONTACT_FORCE = 3.0
#: The hybrid expert counts as pressing where its blend weight is at least this.
HYBRID_WEIGHT = 0.99
#: [s] settling time, then measuring time, of the bias at rest.
SETTLE_SECONDS = 0.5
REST_SECONDS = 1.5
_HYBRID = EXPERTS.index("hybrid")
#: Which estimate is measured: the controller's `palm_wrench_solve` (see the module docstring).
SOLVES = PALM_WRENCH_SOLVES
_DEFAULT_SOLVE: PalmWrenchSolve = DEFAULT_PALM_WRENCH_SOLVE


@dataclass(frozen=True)
class EstimatorRow:
    """One hand in one episode: contact ticks, mean true force [N], median / 90th percentile
    relative error [-], median normal error [N], median smallest singular value of the palm
    Jacobian in contact [-], the median relative error against the low-passed truth [-],
    the share of contact ticks with the arm pressing on the robot itself [-], and where the
    hybrid expert pressed: ticks, median set-point [N] and median true normal force [N]
    (NaN where it did not); the share of contact ticks the robot's own self-contact check
    flagged [-] and the median / 90th percentile relative error over the others [-] (NaN
    with none)."""

    task: str
    kind: str
    variation: str
    seed: int
    hand: str
    success: bool
    contact_ticks: int
    mean_force: float
    median_rel_error: float
    p90_rel_error: float
    median_normal_error: float
    median_sigma_min: float
    median_lag_free_error: float = float("nan")
    self_contact_share: float = 0.0
    pressing_ticks: int = 0
    setpoint: float = float("nan")
    true_normal: float = float("nan")
    flagged_share: float = 0.0
    median_rel_error_unflagged: float = float("nan")
    p90_rel_error_unflagged: float = float("nan")


@dataclass(frozen=True)
class RestBias:
    """The estimate at rest, nothing touching: median |f_est| per hand [N]."""

    task: str
    bias: tuple[float, float]


@dataclass
class _Trace:
    """Per contact tick, for one hand."""

    true: list[float] = field(default_factory=list)
    rel: list[float] = field(default_factory=list)
    lag_free: list[float] = field(default_factory=list)
    normal: list[float] = field(default_factory=list)
    sigma: list[float] = field(default_factory=list)
    self_contact: list[float] = field(default_factory=list)
    flagged: list[bool] = field(default_factory=list)
    setpoint: list[float] = field(default_factory=list)
    true_normal: list[float] = field(default_factory=list)


def _self_contact(sim, arm_geoms: np.ndarray) -> np.ndarray:
    """Per arm, the total normal force [N] of its contacts with other parts of the robot."""
    import mujoco

    m, d = sim.model, sim.data
    robot = m.body_rootid[m.geom_bodyid] == m.body("pelvis").id
    out = np.zeros(2)
    f = np.zeros(6)
    for i in range(d.ncon):
        g1, g2 = d.contact.geom[i]
        if d.contact.efc_address[i] < 0 or not (robot[g1] and robot[g2]):
            continue
        for h in range(2):
            if arm_geoms[h, g1] != arm_geoms[h, g2]:  # one side on this arm, the other elsewhere on the robot
                mujoco.mj_contactForce(m, d, i, f)
                out[h] += abs(f[0])
    return out


def _episode_rows(job: tuple) -> list[EstimatorRow]:
    """The rows of one episode, job = (task, kind, variation, seed, max_time, controller)."""
    from hmc_app.demos.demos import run_episode
    from hmc_app.sim.simulation import CONTROL_DT

    task, kind, variation, seed, max_time, controller = job
    traces = [_Trace(), _Trace()]
    holder: dict[str, Any] = {}
    lowpassed = np.zeros((2, 3))
    alpha = 1.0 - np.exp(-controller.observer_gain * CONTROL_DT)

    def on_session(session) -> None:
        holder["session"] = session
        from hmc_app.robot.self_contact import SelfContactCheck, arm_geoms  # loads MuJoCo: not at the CLI's import

        holder["arms"] = arm_geoms(session.sim.model)
        holder["check"] = SelfContactCheck()

    def listener(rec) -> None:
        session = holder["session"]
        truth = rec.palm_force_truth
        lowpassed[:] += alpha * (truth - lowpassed)
        magnitude = np.linalg.norm(truth, axis=1)
        if not (magnitude > CONTACT_FORCE).any():
            return
        rotation = quaternion_wxyz_to_matrix(rec.state.imu_quat)  # pelvis -> world
        normals = session.sim.palm_contact_normals()
        jacobian = session.controller.hands.jacobian
        self_contact = _self_contact(session.sim, holder["arms"])
        flagged = holder["check"].touching(rec.state.q)
        wrench = rec.palm_wrench_estimate
        for h in range(2):
            if magnitude[h] <= CONTACT_FORCE:
                continue
            estimate = rotation @ wrench[h, :3]
            error = estimate - truth[h]
            t = traces[h]
            t.true.append(float(magnitude[h]))
            t.rel.append(float(np.linalg.norm(error) / magnitude[h]))
            t.lag_free.append(float(np.linalg.norm(estimate - lowpassed[h]) / magnitude[h]))
            t.normal.append(float(abs(normals[h] @ error)))
            t.sigma.append(float(np.linalg.svd(jacobian[h], compute_uv=False)[-1]))
            t.self_contact.append(float(self_contact[h]))
            t.flagged.append(bool(flagged[h]))
            cmd = rec.command
            if cmd is not None and rec.weights[_HYBRID] >= HYBRID_WEIGHT:
                hy = cmd.profiles.hybrid
                setpoint = float(np.linalg.norm(hy.force_selection[h] * hy.force[h]))
                if setpoint > 0:
                    t.setpoint.append(setpoint)
                    t.true_normal.append(float(normals[h] @ truth[h]))

    result = run_episode(
        task,
        kind,
        variation,
        seed,
        max_time=max_time,
        listener=listener,
        on_session=on_session,
        controller=controller,
    )
    rows = []
    for h, t in enumerate(traces):
        if not t.true:
            continue
        trusted = np.array(t.rel)[~np.array(t.flagged)]
        rows.append(
            EstimatorRow(
                task,
                kind,
                variation,
                seed,
                HANDS[h],
                result.success,
                len(t.true),
                float(np.mean(t.true)),
                float(np.median(t.rel)),
                float(np.percentile(t.rel, 90)),
                float(np.median(t.normal)),
                float(np.median(t.sigma)),
                float(np.median(t.lag_free)),
                float(np.mean(np.array(t.self_contact) > CONTACT_FORCE)),
                len(t.setpoint),
                float(np.median(t.setpoint)) if t.setpoint else float("nan"),
                float(np.median(t.true_normal)) if t.true_normal else float("nan"),
                float(np.mean(t.flagged)),
                float(np.median(trusted)) if trusted.size else float("nan"),
                float(np.percentile(trusted, 90)) if trusted.size else float("nan"),
            )
        )
    return rows


def _percent(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.0f} %"


def _controller(solve: PalmWrenchSolve, observer_gain: float | None):
    """The controller's configuration with this solve and K_o [1/s] (None: its default)."""
    from hmc_app.control.meta_controller import MetaControllerConfig

    config = MetaControllerConfig(palm_wrench_solve=solve)
    return config if observer_gain is None else dataclasses.replace(config, observer_gain=observer_gain)


def bench_estimator(
    tasks: tuple[str, ...] | list[str] = TASK_NAMES,
    *,
    kinds: tuple[str, ...] | list[str] = ("multi", "position"),
    variations: tuple[str, ...] | list[str] = VARIATIONS,
    seeds: int = 1,
    max_time: float | None = None,
    solve: PalmWrenchSolve = _DEFAULT_SOLVE,
    observer_gain: float | None = None,
    workers: int = 1,
) -> list[EstimatorRow]:
    """One row per hand in contact per episode: every task x kind x variation x seed
    (seeds 0 .. seeds - 1); max_time caps each episode's simulated time [s]; solve:
    the controller's `palm_wrench_solve`, "joint" (its default) or "arm"; observer_gain:
    the controller's K_o [1/s] (None: its default); workers: episodes run at once (processes
    on this machine; the rows are the same for any number)."""
    from hmc_app.job_runner import Backend, run_jobs

    if solve not in SOLVES:
        raise ConfigError(f"solve must be one of {', '.join(SOLVES)}, got {solve!r}")
    controller = _controller(solve, observer_gain)
    jobs = [
        (task, kind, variation, seed, max_time, controller)
        for task in tasks
        for kind in kinds
        for variation in variations
        for seed in range(seeds)
    ]
    return [row for rows in run_jobs(_episode_rows, jobs, Backend(workers=workers)) for row in rows]


def rest_bias(
    tasks: tuple[str, ...] | list[str] = TASK_NAMES,
    *,
    solve: PalmWrenchSolve = _DEFAULT_SOLVE,
    observer_gain: float | None = None,
) -> list[RestBias]:
    """Each task scene held in its initial posture: the median estimate magnitude per hand,
    with the controller's `palm_wrench_solve` = solve and K_o = observer_gain [1/s] (None:
    its default)."""
    from hmc_app.demos.scripted_expert import COMMAND_EVERY
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    out = []
    for task in tasks:
        config = _controller(solve, observer_gain)
        session = ControlSession(Simulation(task), config=config)
        hold = session.hold_command()
        dt = session.sim.control_dt
        settle = int(round(SETTLE_SECONDS / dt))
        samples = []
        for tick in range(settle + int(round(REST_SECONDS / dt))):
            if tick % COMMAND_EVERY == 0:  # a command stream, as an operator's, so the watchdog stays quiet
                session.command(hold)
            rec = session.step()
            if rec.mode != "active":
                raise RuntimeError(f"{task}: the controller left the hold ({rec.mode}) while the bias was measured")
            if tick >= settle:
                samples.append(np.linalg.norm(rec.palm_wrench_estimate[:, :3], axis=1))
        median = np.median(np.array(samples), axis=0)
        out.append(RestBias(task, (float(median[0]), float(median[1]))))
    return out


def format_estimator_bench(
    rows: list[EstimatorRow], rest: list[RestBias], solve: str = _DEFAULT_SOLVE, observer_gain: float | None = None
) -> str:
    """The benchmark's table, as Markdown."""
    from hmc_app.control.meta_controller import MetaControllerConfig

    gain = MetaControllerConfig().observer_gain if observer_gain is None else observer_gain
    lines = [
        f"Palm-force estimate (palm_wrench_solve={solve}, observer gain {gain:g} 1/s) against the simulator's contact "
        f"force, ticks with true force > {CONTACT_FORCE:g} N",
        "",
        "| task | kind | variation | seed | hand | success | contact ticks | mean true force [N] | median rel. error "
        "| p90 rel. error | median normal error [N] | median lag-free error | median sigma_min(J) | self-contact "
        "| flagged: arm on the body | median / p90 rel. error, not flagged | hybrid set-point [N] | true normal [N] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        pressing = f"{r.setpoint:.1f} | {r.true_normal:.1f} ({r.pressing_ticks} ticks)" if r.pressing_ticks else "- | -"
        lines.append(
            f"| {r.task} | {r.kind} | {r.variation} | {r.seed} | {r.hand} | {'yes' if r.success else 'no'} "
            f"| {r.contact_ticks} | {r.mean_force:.1f} | {100 * r.median_rel_error:.0f} % "
            f"| {100 * r.p90_rel_error:.0f} % | {r.median_normal_error:.1f} | {100 * r.median_lag_free_error:.0f} % "
            f"| {r.median_sigma_min:.4f} "
            f"| {100 * r.self_contact_share:.0f} % | {100 * r.flagged_share:.0f} % "
            f"| {_percent(r.median_rel_error_unflagged)} / {_percent(r.p90_rel_error_unflagged)} | {pressing} |"
        )
    lines += [
        "",
        "Bias at rest (initial posture held, nothing touching): median |f_est| [N]",
        "",
    ]
    lines += ["| task | left | right |", "|---|---|---|"]
    lines += [f"| {b.task} | {b.bias[0]:.3f} | {b.bias[1]:.3f} |" for b in rest]
    return "\n".join(lines)
