"""The same seeds give the same episodes: a stored reference trajectory per task.

A change made for speed must not change what the loop computes. Each task's scripted
multi-expert episode (seen, seed 0) and position episode (seen, seed 1) run for
`SECONDS`; every `EVERY` ticks the test samples the full MuJoCo state (qpos, qvel: robot
and task objects), the motor command, the palm-wrench estimate and the true palm forces,
and compares them with `tests/episode_reference.npz` (a tolerance of 1e-6 in each unit,
so only round-off from another CPU's vector units passes, never a change of behaviour).

Two things are not compared, because MuJoCo's results for them differ from one CPU to
another (its vector code) by far more than round-off within a few ticks: the state of a
task object resting free on its contacts (the bottle, a free joint: its qpos differs by
~3e-5 m and its qvel by ~3e-3 m/s between an Intel and an AMD CPU from the first 0.25 s
on, while the robot's command is equal to 1e-12), and what follows once the hands touch
such an object (the bottle's episode is compared up to `HORIZON`, before the squeeze).

A change that means to change behaviour (a script, a gain, the estimator) refreshes the
reference, and says so in its commit:

    HMC_REFRESH_EPISODE_REFERENCE=1 .venv/bin/python -m pytest tests/test_episode_reference.py
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hmc_app.demos.demos import run_episode
from hmc_app.sim.simulation import CONTROL_DT

REFERENCE = Path(__file__).resolve().parent / "episode_reference.npz"
SECONDS = 3.0  # [s] the first contacts come at 1.6-2.2 s
EVERY = 25
EPISODES = (
    ("wipe_table", "multi", 0),
    ("lift_bottle", "multi", 0),
    ("open_drawer", "multi", 0),
    ("wipe_table", "position", 1),
    ("open_drawer", "position", 1),
)
ATOL = 1e-6
#: [s] per task, a shorter comparison: the bottle's is cut before the hands touch it.
HORIZON = {"lift_bottle": 2.0}


def _compared_columns(task: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The qpos and qvel columns compared (None: all): every joint but the free joints of
    the task's objects (the robot's own floating base, the pelvis, is compared)."""
    import mujoco

    from hmc_app.sim.simulation import Simulation

    m = Simulation(task, variation="seen", seed=0).model
    free = [
        j
        for j in range(m.njnt)
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE and m.body(m.jnt_bodyid[j]).name != "pelvis"
    ]
    if not free:
        return None
    qpos = np.ones(m.nq, dtype=bool)
    qvel = np.ones(m.nv, dtype=bool)
    for j in free:
        qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + 7] = False
        qvel[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 6] = False
    return qpos, qvel


def _trajectory(task: str, kind: str, seed: int) -> dict[str, np.ndarray]:
    samples: dict[str, list[np.ndarray]] = {"qpos": [], "qvel": [], "tau_ff": [], "wrench": [], "truth": []}
    holder = {}

    def listener(rec) -> None:
        if rec.tick % EVERY:
            return
        d = holder["session"].sim.data
        samples["qpos"].append(d.qpos.copy())
        samples["qvel"].append(d.qvel.copy())
        samples["tau_ff"].append(rec.motor.tau_ff.copy())
        samples["wrench"].append(rec.palm_wrench_estimate.ravel().copy())
        samples["truth"].append(rec.palm_force_truth.ravel().copy())

    run_episode(
        task,
        kind,
        "seen",
        seed,
        max_time=SECONDS,
        listener=listener,
        on_session=lambda s: holder.__setitem__("session", s),
    )
    return {k: np.array(v) for k, v in samples.items()}


def _key(task: str, kind: str, seed: int, field: str) -> str:
    return f"{task}/{kind}/{seed}/{field}"


@pytest.fixture(scope="module")
def trajectories() -> dict[str, np.ndarray]:
    out = {}
    for task, kind, seed in EPISODES:
        for field, values in _trajectory(task, kind, seed).items():
            out[_key(task, kind, seed, field)] = values
    if os.environ.get("HMC_REFRESH_EPISODE_REFERENCE") == "1":
        np.savez_compressed(REFERENCE, **out)
    return out


@pytest.mark.parametrize(("task", "kind", "seed"), EPISODES)
def test_the_episode_is_the_stored_one(trajectories, task, kind, seed):
    assert REFERENCE.exists(), f"{REFERENCE.name} is missing: refresh it (see this module's docstring)"
    columns = _compared_columns(task)
    with np.load(REFERENCE) as ref:
        for field in ("qpos", "qvel", "tau_ff", "wrench", "truth"):
            key = _key(task, kind, seed, field)
            assert key in ref, f"{key} is not in the reference: refresh it (see this module's docstring)"
            got, want = trajectories[key], ref[key]
            assert got.shape == want.shape, (key, got.shape, want.shape)
            samples = round(HORIZON.get(task, SECONDS) / (CONTROL_DT * EVERY)) + 1
            got, want = got[:samples], want[:samples]
            if field in ("qpos", "qvel") and columns is not None:
                keep = columns[0] if field == "qpos" else columns[1]
                got, want = got[:, keep], want[:, keep]
            bad = np.argwhere(~np.isclose(got, want, rtol=0, atol=ATOL))
            assert not len(bad), (
                f"{key}: {len(bad)} values differ from the reference, first at sample {bad[0][0]} "
                f"(tick {bad[0][0] * EVERY}): {got[tuple(bad[0])]!r} against {want[tuple(bad[0])]!r}"
            )


def test_the_reference_would_catch_a_changed_episode(trajectories):
    """The comparison can fail: another seed's episode differs from the stored one."""
    other = _trajectory("lift_bottle", "multi", 1)
    with np.load(REFERENCE) as ref:
        want = ref[_key("lift_bottle", "multi", 0, "qpos")]
    assert not np.allclose(other["qpos"], want, rtol=0, atol=ATOL)
