"""Open Drawer task: seeded variations, latch physics, stage flags and checks against the
simulator's ground truth (MjData written only here, in the tests)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hmc_app.errors import UnknownNameError
from hmc_app.robot.g1_constants import RIGHT_ARM_JOINTS
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.tasks.open_drawer import (
    CONTACT_FORCE_LIMIT,
    LATCH_FORCE,
    LATCH_RANGE,
    PULLED_OPENING,
    SEEN_OFFSETS,
    SUCCESS_OPENING,
    UNSEEN_OFFSETS,
    OpenDrawer,
    latch_force,
)


def _sim(seed: int = 0, variation: str = "seen") -> Simulation:
    return Simulation("open_drawer", variation=variation, seed=seed)


def _opening(sim: Simulation) -> float:
    return float(sim.data.qpos[sim.model.joint("drawer_slide").qposadr[0]])


def _set_opening(sim: Simulation, q: float) -> None:
    sim.data.qpos[sim.model.joint("drawer_slide").qposadr[0]] = q
    mujoco.mj_forward(sim.model, sim.data)


def _pull(sim: Simulation, force: float, seconds: float, stop_at: float | None = None) -> float:
    """Pull the drawer body along its opening direction with `force` [N] (xfrc_applied at
    its centre of mass) for `seconds`; returns the largest opening reached [m]."""
    m, d = sim.model, sim.data
    drawer = m.body("drawer").id
    d.xfrc_applied[drawer, :3] = force * d.xmat[drawer].reshape(3, 3)[:, 0] * -1.0  # slide axis is -x
    most = 0.0
    for _ in range(int(round(seconds / sim.control_dt))):
        sim.step()
        most = max(most, _opening(sim))
        if stop_at is not None and most > stop_at:
            break
    d.xfrc_applied[drawer] = 0.0
    return most


def _pose_palm(sim: Simulation, target, axis=(0.0, 0.0, -1.0), iters: int = 300) -> float:
    """Damped least-squares IK on the right arm: right_palm to `target` [m] with the hand's
    long axis (wrist-yaw link x) along `axis`; writes qpos, runs mj_forward; returns the
    remaining position error [m]."""
    m, d = sim.model, sim.data
    qadr = np.array([m.joint(j).qposadr[0] for j in RIGHT_ARM_JOINTS])
    dadr = np.array([m.joint(j).dofadr[0] for j in RIGHT_ARM_JOINTS])
    ids = [m.joint(j).id for j in RIGHT_ARM_JOINTS]
    lo, hi = m.jnt_range[ids, 0], m.jnt_range[ids, 1]
    site, hand = m.site("right_palm").id, m.body("right_wrist_yaw_link").id
    target, axis = np.asarray(target, float), np.asarray(axis, float)
    q = np.array([-1.2, -0.3, 0.3, 0.6, 0.3, 0.6, 0.3])  # a reach-forward-down seed
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(iters):
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        err_p = target - d.site_xpos[site]
        err_r = np.cross(d.xmat[hand].reshape(3, 3)[:, 0], axis)
        mujoco.mj_jacSite(m, d, jacp, jacr, site)
        jac = np.vstack([jacp[:, dadr], 0.3 * jacr[:, dadr]])
        err = np.concatenate([err_p, 0.3 * err_r])
        dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-3 * np.eye(6), err)
        dq *= min(1.0, 0.2 / max(np.linalg.norm(dq), 1e-9))
        q = np.clip(q + dq, lo, hi)
    d.qpos[qadr] = q
    mujoco.mj_forward(m, d)
    return float(np.linalg.norm(target - d.site_xpos[site]))


def _slot_centre(sim: Simulation) -> np.ndarray:
    """Centre [m] of the handle slot's cross-section at the bar's mid-height."""
    m, d = sim.model, sim.data
    bar = d.geom_xpos[m.geom("drawer_handle_bar").id]
    slot = d.site_xpos[m.site("drawer_handle_slot").id]
    return np.array([slot[0], slot[1], bar[2]])


def _robot_task_contacts(sim: Simulation) -> list[tuple[str, str, float]]:
    m, d, t = sim.model, sim.data, sim.task
    assert isinstance(t, OpenDrawer)
    out = []
    for i in range(d.ncon):
        c = d.contact[i]
        if (t._robot_geom[c.geom1] and t._task_geom[c.geom2]) or (t._robot_geom[c.geom2] and t._task_geom[c.geom1]):
            out.append((m.geom(c.geom1).name, m.geom(c.geom2).name, float(c.dist)))
    return out


# -- variations ------------------------------------------------------------------------------
def test_params_deterministic_per_seed_and_differ_across_seeds():
    assert OpenDrawer(seed=3).params == OpenDrawer(seed=3).params
    assert OpenDrawer(variation="unseen", seed=3).params == OpenDrawer(variation="unseen", seed=3).params
    assert OpenDrawer(seed=3).params != OpenDrawer(seed=4).params
    a, b = _sim(seed=5), _sim(seed=5)
    np.testing.assert_array_equal(a.model.body("cabinet").pos, b.model.body("cabinet").pos)
    np.testing.assert_array_equal(a.model.body("cabinet").quat, b.model.body("cabinet").quat)


def test_seen_and_unseen_offsets_are_disjoint():
    seen = [OpenDrawer(variation="seen", seed=s).params for s in range(200)]
    unseen = [OpenDrawer(variation="unseen", seed=s).params for s in range(200)]
    for key in ("dx", "dy", "yaw"):
        s = np.abs([getattr(p, key) for p in seen])
        u = np.abs([getattr(p, key) for p in unseen])
        assert s.max() <= SEEN_OFFSETS[key][1]
        assert UNSEEN_OFFSETS[key][0] <= u.min() and u.max() <= UNSEEN_OFFSETS[key][1]
        assert s.max() < u.min(), key  # every unseen coordinate lies outside the seen range
        # Both signs are drawn.
        assert min(getattr(p, key) for p in unseen) < 0 < max(getattr(p, key) for p in unseen)


def test_unknown_variation_raises():
    with pytest.raises(UnknownNameError):
        OpenDrawer(variation="kitchen")
    with pytest.raises(UnknownNameError):
        OpenDrawer().sample_params(np.random.default_rng(0), "kitchen")


# -- latch and scene physics -------------------------------------------------------------
def test_latch_force_profile():
    assert latch_force(0.0) == pytest.approx(LATCH_FORCE)
    assert latch_force(LATCH_RANGE / 2) == pytest.approx(LATCH_FORCE / 2)
    assert latch_force(LATCH_RANGE) == 0.0 and latch_force(0.2) == 0.0
    assert LATCH_FORCE > 20.0  # the paper: over 20 N to break


@pytest.mark.parametrize("variation,seed", [("seen", 1), ("unseen", 1)])
def test_scene_holds_still_for_one_second_without_warnings(variation, seed):
    sim = _sim(seed=seed, variation=variation)
    assert _robot_task_contacts(sim) == []  # the crouched robot and pre-reach arm clear the cabinet
    for _ in range(500):
        sim.step()  # raises SimulationInstabilityError on any MuJoCo warning
    assert all(sim.data.warning[i].number == 0 for i in range(len(sim.data.warning)))
    assert abs(_opening(sim)) < 1e-3
    dof = sim.model.joint("drawer_slide").dofadr[0]
    assert sim.data.qfrc_applied[dof] == pytest.approx(-LATCH_FORCE, rel=0.05)  # latch holding
    s = sim.task_status()
    assert not s.success and s.failure is None and not s.stages["hand_inserted"] and not s.stages["pulled"]
    assert s.metrics["max_contact_force"] == 0.0  # the sagging arm never rests on the handle


def test_15_newton_pull_does_not_break_latch_but_40_newton_does():
    sim = _sim(seed=2)
    assert _pull(sim, 15.0, 1.0) < LATCH_RANGE
    assert not sim.task_status().stages["pulled"]
    sim.reset()
    assert _pull(sim, 40.0, 1.0, stop_at=PULLED_OPENING) > PULLED_OPENING
    s = sim.task_status()
    assert s.stages["pulled"] and s.metrics["latch_force"] == 0.0 and s.failure is None


# -- success and stages ------------------------------------------------------------------
def test_success_from_drawer_opening():
    sim = _sim(seed=0)
    _set_opening(sim, 0.10)
    s = sim.task_status()
    assert not s.success and s.stages["pulled"]
    assert s.metrics["opening"] == pytest.approx(0.10)
    _set_opening(sim, 0.22)
    assert sim.task_status().success
    assert SUCCESS_OPENING == pytest.approx(0.20)


def test_the_outcome_latches_the_first_failure_decides_the_episode():
    sim = _sim(seed=0)
    start = sim.data.qpos.copy()
    front = sim.data.geom_xpos[sim.model.geom("drawer_front").id].copy()
    assert not sim.task_status().done
    _pose_palm(sim, [front[0] - 0.005, front[1], 0.60])  # rammed into the drawer front
    rammed = sim.task_status()
    assert rammed.failure is not None
    assert not rammed.success and rammed.failure.startswith("excessive_contact_force")
    sim.data.qpos[:] = start  # the hand back where it was, and then the drawer opened
    _set_opening(sim, 0.22)
    s = sim.task_status()
    assert s.metrics["opening"] == pytest.approx(0.22)  # live metrics: the task alone would call it a success
    assert not s.success and s.failure == rammed.failure and s.done
    sim.reset()  # a new episode
    assert not sim.task_status().done


def test_hand_inserted_when_palm_is_posed_in_slot():
    sim = _sim(seed=4)
    assert not sim.task_status().stages["hand_inserted"]
    # Fingers down, palm half-way up the bar: inside the slot and not touching the handle.
    assert _pose_palm(sim, _slot_centre(sim) + [0, 0, 0.01]) < 2e-3
    assert sim.task_status().stages["hand_inserted"]
    assert [c for c in _robot_task_contacts(sim) if c[2] < 0] == []  # the slot admits the hand
    # Latched: moving the hand away keeps the stage once after_step has seen it.
    sim.task.after_step(sim.model, sim.data, sim.context())
    _pose_palm(sim, _slot_centre(sim) + [-0.15, 0, 0.1])
    assert sim.task_status().stages["hand_inserted"]


def _in_slot_volume(sim: Simulation, point) -> bool:
    """Whether `point` [m] (world) is inside the `drawer_handle_slot` box site."""
    m, d = sim.model, sim.data
    sid = m.site("drawer_handle_slot").id
    local = d.site_xmat[sid].reshape(3, 3).T @ (np.asarray(point) - d.site_xpos[sid])
    return bool(np.all(np.abs(local) <= m.site_size[sid]))


def _capsule_ends(sim: Simulation) -> tuple[np.ndarray, np.ndarray, float]:
    """The right hand capsule's axis end points [m] (lower one first) and its radius [m]."""
    m, d = sim.model, sim.data
    g = m.geom("right_hand_collision").id
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2] * m.geom_size[g][1]
    ends = sorted([d.geom_xpos[g] + axis, d.geom_xpos[g] - axis], key=lambda e: e[2])
    return ends[0], ends[1], float(m.geom_size[g][0])


def test_hand_capsule_in_slot_counts_as_inserted_while_the_palm_site_is_above_the_slot():
    sim = _sim(seed=4)
    # Fingers down, palm 2 cm above the slot volume's top: the capsule's far end is half-way
    # down the bar, between the bar and the drawer front.
    assert _pose_palm(sim, _slot_centre(sim) + [0, 0, 0.07]) < 2e-3
    palm = sim.data.site_xpos[sim.model.site("right_palm").id]
    tip, _, radius = _capsule_ends(sim)
    bar = sim.model.geom("drawer_handle_bar").id
    bar_top = sim.data.geom_xpos[bar][2] + sim.model.geom_size[bar][2]
    assert not _in_slot_volume(sim, palm)
    assert _in_slot_volume(sim, tip) and tip[2] - radius < bar_top - 0.03
    # A pose the slot admits: at most touching the bar's inner face (under 2 mm), as a hooked hand does.
    assert all(c[2] > -2e-3 for c in _robot_task_contacts(sim))
    assert sim.task_status().stages["hand_inserted"]


def test_hand_above_the_slot_is_not_inserted():
    sim = _sim(seed=4)
    # Fingers down over the slot, the capsule's lowest point 2 cm above the bar's top.
    assert _pose_palm(sim, _slot_centre(sim) + [0, 0, 0.15]) < 5e-3
    tip, top, radius = _capsule_ends(sim)
    bar = sim.model.geom("drawer_handle_bar").id
    bar_top = sim.data.geom_xpos[bar][2] + sim.model.geom_size[bar][2]
    assert tip[2] - radius > bar_top + 0.015
    assert not _in_slot_volume(sim, tip) and not _in_slot_volume(sim, top)
    assert not sim.task_status().stages["hand_inserted"]
    # Beside the slot at the bar's height (over the right standoff and beyond): not in it either.
    assert _pose_palm(sim, _slot_centre(sim) + [0, -0.12, 0.07]) < 5e-3
    assert not sim.task_status().stages["hand_inserted"]


def test_hand_rammed_into_drawer_front_is_excessive_contact_force():
    sim = _sim(seed=0)
    # Palm inside the drawer front panel (hand ~4 cm deep in the wood): a ramming contact.
    front = sim.data.geom_xpos[sim.model.geom("drawer_front").id]
    _pose_palm(sim, [front[0] - 0.005, front[1], 0.60])
    s = sim.task_status()
    assert s.metrics["contact_force"] > CONTACT_FORCE_LIMIT
    assert s.failure is not None and s.failure.startswith("excessive_contact_force")
