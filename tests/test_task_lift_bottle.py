"""Lift Bottle task: seeded parameters, scene physics and the success/failure detectors,
checked against the simulator's ground truth (forces applied through MjData.xfrc_applied)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hmc_app.errors import UnknownNameError
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.sim.simulation import DEFAULT_HOLD_KD, DEFAULT_HOLD_KP, Simulation
from hmc_app.sim.tasks import make_task
from hmc_app.sim.tasks.lift_bottle import (
    BOTTLE_HEIGHT,
    BOTTLE_XY,
    CRUSH_LIMIT,
    POSITION_NOISE,
    SEEN_RANGES,
    TABLE_TOP_HEIGHT,
    UNSEEN_RANGES,
    LiftBottle,
    LiftBottleParams,
)

G = 9.81


def _sim(seed: int = 0, variation: str = "seen") -> Simulation:
    return Simulation("lift_bottle", seed=seed, variation=variation)


def _bottle(sim: Simulation) -> tuple[int, int, int]:
    m = sim.model
    body = m.body("bottle").id
    return body, int(m.joint("bottle_joint").qposadr[0]), int(m.joint("bottle_joint").dofadr[0])


def _hold_bottle_at(sim: Simulation, z_centre: float) -> None:
    """Test-side PD wrench on the bottle: gravity compensation plus position and
    orientation springs, toward its centre at (x0, y0, z_centre) upright."""
    m, d = sim.model, sim.data
    body, _, dadr = _bottle(sim)
    mass = m.body_subtreemass[body]
    pos = d.xpos[body]
    vel = d.qvel[dadr : dadr + 3]
    omega = d.qvel[dadr + 3 : dadr + 6] @ d.xmat[body].reshape(3, 3).T  # body-local -> world
    axis = d.xmat[body].reshape(3, 3)[:, 2]
    target = np.array([sim.task.params.x, sim.task.params.y, z_centre])
    force = mass * (400.0 * (target - pos) - 40.0 * vel) + [0.0, 0.0, mass * G]
    torque = 2.0 * np.cross(axis, [0.0, 0.0, 1.0]) - 0.1 * omega
    d.xfrc_applied[body, :3] = force
    d.xfrc_applied[body, 3:] = torque


def _rest_centre_z() -> float:
    return TABLE_TOP_HEIGHT + BOTTLE_HEIGHT / 2


# -- parameters ------------------------------------------------------------------------


def test_same_seed_same_params_different_seed_different_params():
    assert LiftBottle(seed=7).params == LiftBottle(seed=7).params
    assert LiftBottle(seed=7, variation="unseen").params == LiftBottle(seed=7, variation="unseen").params
    assert LiftBottle(seed=7).params != LiftBottle(seed=8).params
    assert isinstance(LiftBottle(seed=1).params, LiftBottleParams)
    with pytest.raises(Exception):  # noqa: B017  (frozen: any error on assignment passes)
        LiftBottle(seed=1).params.mass = 1.0  # type: ignore[misc]


def test_seen_and_unseen_ranges_are_disjoint_over_many_seeds():
    for key, (lo, hi) in SEEN_RANGES.items():
        for band in UNSEEN_RANGES[key]:
            assert band[1] < lo or band[0] > hi, key
    seen = [LiftBottle(seed=s).params for s in range(300)]
    unseen = [LiftBottle(seed=s, variation="unseen").params for s in range(300)]
    for key, (lo, hi) in SEEN_RANGES.items():
        sv = np.array([getattr(p, key) for p in seen])
        uv = np.array([getattr(p, key) for p in unseen])
        assert ((sv >= lo) & (sv <= hi)).all(), key
        assert ((uv < lo) | (uv > hi)).all(), key
        assert (uv < lo).any() and (uv > hi).any(), key  # both unseen bands are drawn
    for p in seen + unseen:
        assert abs(p.x - BOTTLE_XY[0]) <= POSITION_NOISE and abs(p.y - BOTTLE_XY[1]) <= POSITION_NOISE


def test_unknown_variation_raises():
    with pytest.raises(UnknownNameError):
        LiftBottle(variation="novel")
    with pytest.raises(UnknownNameError):
        make_task("lift_bottle", variation="novel")
    with pytest.raises(UnknownNameError):
        LiftBottle().sample_params(np.random.default_rng(0), "novel")


# -- scene -----------------------------------------------------------------------------


def test_scene_uses_the_sampled_bottle_and_its_contact_model():
    # a low-friction bottle: default max-mixing would give the table's 0.8 instead
    seed = next(s for s in range(100) if LiftBottle(seed=s, variation="unseen").params.friction < 0.6)
    sim = _sim(seed=seed, variation="unseen")
    m, d, p = sim.model, sim.data, sim.task.params
    g = m.geom("bottle_geom").id
    body, _, _ = _bottle(sim)
    assert m.geom_size[g][0] == pytest.approx(p.radius)
    assert m.body_mass[body] == pytest.approx(p.mass)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    for _ in range(5):
        sim.step()
    table = {m.geom(n).id for n in ("table_top",)}
    bottle_contacts = [c for c in d.contact[: d.ncon] if g in (c.geom1, c.geom2)]
    assert bottle_contacts and all({c.geom1, c.geom2} - {g} <= table for c in bottle_contacts)
    for c in bottle_contacts:
        assert c.dim == 4  # torsional friction: a squeeze resists spinning
        assert c.friction[0] == pytest.approx(p.friction)  # the bottle's friction wins


def test_pregrasp_puts_the_hands_beside_the_bottle_without_touching():
    sim = _sim(seed=0)
    m, d, p = sim.model, sim.data, sim.task.params
    mid = _rest_centre_z()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        c = d.geom_xpos[m.geom(f"{side}_hand_collision").id]
        gap = sign * (c[1] - p.y) - p.radius - 0.035  # capsule surface to bottle surface
        assert 0.005 < gap < 0.05, (side, gap)
        assert abs(c[0] - p.x) < 0.03 and abs(c[2] - mid) < 0.03
    assert sim.task_status().stages["contact_both"] is False


def test_bottle_rests_upright_and_still_with_the_robot_holding_still():
    for seed, variation in ((0, "seen"), (5, "unseen")):
        sim = _sim(seed=seed, variation=variation)
        body, qadr, dadr = _bottle(sim)
        start = sim.data.qpos[qadr : qadr + 3].copy()
        for _ in range(500):  # 1 s; a MuJoCo warning would raise SimulationInstabilityError
            sim.step()
        d = sim.data
        assert all(d.warning[i].number == 0 for i in range(len(d.warning)))
        assert np.linalg.norm(d.qpos[qadr : qadr + 3] - start) < 1e-3
        assert np.linalg.norm(d.qvel[dadr : dadr + 6]) < 1e-2
        s = sim.task_status()
        assert s.metrics["tilt"] < 0.01 and abs(s.metrics["bottle_height"]) < 2e-3
        assert s.failure is None and not s.success and not s.stages["lifted"]
        assert s.metrics["squeeze_force"] == 0.0


# -- outcome detectors -----------------------------------------------------------------


def _raise_and_hold(sim: Simulation, duration: float, lift: float = 0.12) -> None:
    """Raise the bottle (bottom `lift` above the table) over 0.3 s, then hold it."""
    z0 = _rest_centre_z()
    t_end = sim.time + duration
    while sim.time < t_end - 1e-9:
        frac = min(1.0, sim.time / 0.3)
        _hold_bottle_at(sim, z0 + lift * frac)
        sim.step()


def test_lifted_and_held_for_three_seconds_is_success_but_one_second_is_not():
    sim = _sim(seed=1)
    _raise_and_hold(sim, 0.3 + 1.0)
    s = sim.task_status()
    assert s.stages["lifted"] and s.stages["held"]
    assert not s.success and s.failure is None
    assert s.metrics["bottle_height"] == pytest.approx(0.12, abs=0.01)
    _raise_and_hold(sim, 2.2)
    s = sim.task_status()
    assert s.success and s.failure is None and s.done
    assert s.metrics["hold_time"] >= 3.0 - 1e-6


def test_hold_clock_restarts_when_the_bottle_dips_below_ten_centimetres():
    sim = _sim(seed=2)
    _raise_and_hold(sim, 2.3)
    _raise_and_hold(sim, 0.4, lift=0.06)  # dips, still lifted: not dropped
    assert sim.task_status().failure is None
    _raise_and_hold(sim, 2.5)
    s = sim.task_status()
    assert not s.success and s.metrics["hold_time"] < 3.0


def test_raised_then_released_bottle_is_dropped():
    sim = _sim(seed=4)
    _raise_and_hold(sim, 0.6)
    sim.data.xfrc_applied[:] = 0.0
    for _ in range(500):
        sim.step()
        if sim.task_status().done:
            break
    s = sim.task_status()
    assert s.failure == "dropped" and not s.success and s.stages["lifted"]


def test_bottle_knocked_over_is_dropped():
    sim = _sim(seed=6)
    d = sim.data
    body, _, _ = _bottle(sim)
    for k in range(1000):
        # a push near the top: a horizontal force and its moment about the centre
        if k < 100:
            d.xfrc_applied[body, :3] = [3.0, 0.0, 0.0]
            d.xfrc_applied[body, 3:] = np.cross([0.0, 0.0, BOTTLE_HEIGHT / 2], [3.0, 0.0, 0.0])
        else:
            d.xfrc_applied[body] = 0.0
        sim.step()
        if sim.task_status().done:
            break
    s = sim.task_status()
    assert s.failure == "dropped" and not s.stages["lifted"]


def _squeeze(sim: Simulation, force: float, steps: int) -> None:
    """Press both hands inward onto the bottle with `force` [N] each (compliant arms)."""
    m, d = sim.model, sim.data
    kp = DEFAULT_HOLD_KP.copy()
    kp[3:] *= 0.2
    sim.set_upper_command(MotorCommand.hold(sim.upper_qpos(), kp=kp, kd=DEFAULT_HOLD_KD))
    for _ in range(steps):
        for side, sign in (("left", 1.0), ("right", -1.0)):
            d.xfrc_applied[m.body(f"{side}_wrist_yaw_link").id, :3] = [0.0, -sign * force, 0.0]
        sim.step()
        if sim.task_status().done:
            break


def test_two_opposing_80_newton_pushes_crush_the_bottle():
    sim = _sim(seed=0)
    _squeeze(sim, 80.0, 500)
    s = sim.task_status()
    assert s.failure == "crushed" and s.stages["contact_both"]
    assert s.metrics["squeeze_force_filtered"] > CRUSH_LIMIT


def test_a_moderate_squeeze_touches_with_both_hands_without_crushing():
    sim = _sim(seed=0)
    _squeeze(sim, 8.0, 400)
    s = sim.task_status()
    assert s.failure is None and s.stages["contact_both"]
    assert 5.0 < s.metrics["squeeze_force"] < CRUSH_LIMIT


def test_a_compliant_squeeze_lifts_the_bottle_by_friction_and_a_weak_one_does_not():
    """The modality the task rewards: ~8 N per hand holds a seen bottle, 1 N lets it slip."""
    results = {}
    for force in (8.0, 1.0):
        sim = _sim(seed=0)
        m, d = sim.model, sim.data
        kp = DEFAULT_HOLD_KP.copy()
        kp[3:] *= 0.2
        sim.set_upper_command(MotorCommand.hold(sim.upper_qpos(), kp=kp, kd=DEFAULT_HOLD_KD))
        hands = {s: (m.body(f"{s}_wrist_yaw_link").id, m.geom(f"{s}_hand_collision").id) for s in ("left", "right")}
        z0 = {s: d.geom_xpos[g][2] for s, (_, g) in hands.items()}
        body = m.body("bottle").id
        slip = []  # bottle centre height relative to the hands [m]
        while sim.time < (2.6 if force > 2.0 else 1.6):
            for side, sign in (("left", 1.0), ("right", -1.0)):
                b, g = hands[side]
                z_target = z0[side] + 0.15 * np.clip((sim.time - 0.3) / 0.8, 0.0, 1.0)
                fz = 400.0 * (z_target - d.geom_xpos[g][2]) - 40.0 * d.cvel[b][5] + 12.0
                d.xfrc_applied[b, :3] = [0.0, -sign * force, fz]
            sim.step()
            if sim.time >= 1.6 - 1e-9:  # hands at the top: from here on the hold
                slip.append(d.xpos[body][2] - np.mean([d.geom_xpos[g][2] for _, g in hands.values()]))
        results[force] = sim.task_status()
        if force > 2.0:
            assert abs(slip[-1] - slip[0]) < 2e-3  # 1 s held by friction, not creeping down
    assert results[8.0].stages["held"] and results[8.0].failure is None
    assert results[8.0].metrics["bottle_height"] > 0.10
    assert not results[1.0].stages["lifted"]
