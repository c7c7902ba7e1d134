"""The robot's own self-contact check against the simulator's contacts."""

from __future__ import annotations

import numpy as np

from hmc_app.bench.estimator_bench import _self_contact
from hmc_app.demos.demos import run_episode
from hmc_app.robot.self_contact import SelfContactCheck, arm_geoms
from hmc_app.sim.simulation import Simulation


def test_the_robot_sees_its_elbow_pressed_into_its_torso_from_joint_angles_alone():
    """An unseen drawer whose reach rams the drawer front squeezes the right elbow against
    the torso (the simulator's contact, up to tens of newtons): the check, reading only the
    reported joint angles, flags every tick of that contact, and not many more."""
    check = SelfContactCheck()
    holder: dict = {}
    flags, truth = [], []

    def on_session(session) -> None:
        holder["sim"], holder["arms"] = session.sim, arm_geoms(session.sim.model)

    def listener(rec) -> None:
        flags.append(check.touching(rec.state.q))
        truth.append(_self_contact(holder["sim"], holder["arms"]) > 0)

    run_episode("open_drawer", "multi", "unseen", 1, on_session=on_session, listener=listener)
    f, t = np.array(flags), np.array(truth)
    assert t[:, 1].sum() >= 30  # the elbow did touch the torso
    assert not (t & ~f).any()  # every such tick flagged
    assert f[:, 1].sum() <= 3 * t[:, 1].sum()  # near-contacts within the margin, not the whole episode
    assert not f[:, 0].any() and not t[:, 0].any()


def test_no_arm_touches_the_body_in_the_tasks_starting_postures():
    check = SelfContactCheck()
    for task in ("wipe_table", "lift_bottle", "open_drawer"):
        sim = Simulation(task)
        assert not check.touching(sim.upper_qpos()).any(), task
