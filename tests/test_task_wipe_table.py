"""Wipe Table task: seeded variations, the scene, and erasing/failing from simulator ground truth.

The hand is driven in these tests the way a hybrid force-position controller would drive
it, but from outside the robot: the right arm is made soft (low PD gains plus gravity
compensation as feed-forward) and a wrench on `right_wrist_yaw_link` (data.xfrc_applied)
pushes down with a set force while a stiff horizontal spring drags it along a path.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from hmc_app.errors import UnknownNameError
from hmc_app.robot.g1_constants import RIGHT_ARM_JOINTS, UPPER_BODY_JOINTS
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.sim.simulation import DEFAULT_HOLD_KD, DEFAULT_HOLD_KP, Simulation
from hmc_app.sim.tasks import make_task
from hmc_app.sim.tasks.wipe_table import (
    CELL_SIZE,
    ERASE_FORCE_BAND,
    EXCESSIVE_FORCE,
    FAILURE_FORCE,
    FAILURE_OVERHEAT,
    MARKER_COLS,
    MARKER_ROWS,
    SEEN_REGION_X,
    SEEN_REGION_Y,
    SEEN_TABLE_HEIGHT,
    TABLE_FRICTION,
    UNSEEN_REGION_Y,
    UNSEEN_TABLE_HEIGHT,
    WIPE_RADIUS,
    WipeTable,
)

N_CELLS = MARKER_ROWS * MARKER_COLS
HAND_BODY = "right_wrist_yaw_link"


def _wipe(sim: Simulation) -> WipeTable:
    """The scene's task, as the `WipeTable` it is."""
    assert isinstance(sim.task, WipeTable)
    return sim.task


# -- parameters ------------------------------------------------------------------------
def test_same_seed_same_params_and_different_seeds_differ():
    a = WipeTable(variation="seen", seed=7).params
    b = WipeTable(variation="seen", seed=7).params
    c = WipeTable(variation="seen", seed=8).params
    assert a == b
    assert a != c
    assert WipeTable(variation="unseen", seed=7).params == WipeTable(variation="unseen", seed=7).params


def test_seen_and_unseen_sets_are_disjoint_over_many_seeds():
    seen = [WipeTable(variation="seen", seed=s).params for s in range(300)]
    unseen = [WipeTable(variation="unseen", seed=s).params for s in range(300)]
    for p in seen:
        assert SEEN_TABLE_HEIGHT[0] <= p.table_height <= SEEN_TABLE_HEIGHT[1]
        assert SEEN_REGION_X[0] <= p.region_center[0] <= SEEN_REGION_X[1]
        assert SEEN_REGION_Y[0] <= p.region_center[1] <= SEEN_REGION_Y[1]
    for p in unseen:
        assert not SEEN_TABLE_HEIGHT[0] <= p.table_height <= SEEN_TABLE_HEIGHT[1]
        assert any(lo <= p.table_height <= hi for lo, hi in UNSEEN_TABLE_HEIGHT)
        assert not SEEN_REGION_Y[0] <= p.region_center[1] <= SEEN_REGION_Y[1]
        assert any(lo <= p.region_center[1] <= hi for lo, hi in UNSEEN_REGION_Y)
    assert not {p.table_height for p in seen} & {p.table_height for p in unseen}
    # Both sides of the seen height range are drawn (about +-3 cm outside it).
    heights = np.array([p.table_height for p in unseen])
    assert (heights < SEEN_TABLE_HEIGHT[0]).any() and (heights > SEEN_TABLE_HEIGHT[1]).any()
    assert heights.min() >= SEEN_TABLE_HEIGHT[0] - 0.035 and heights.max() <= SEEN_TABLE_HEIGHT[1] + 0.035


def test_unknown_variation_raises():
    with pytest.raises(UnknownNameError):
        WipeTable(variation="nope")
    task = WipeTable()
    with pytest.raises(UnknownNameError):
        task.sample_params(np.random.default_rng(0), "nope")


# -- scene -----------------------------------------------------------------------------
def test_registry_builds_wipe_table_and_markers_are_visual_only_cells_on_the_top():
    assert isinstance(make_task("wipe_table"), WipeTable)
    sim = Simulation("wipe_table", seed=3)
    m, d, task = sim.model, sim.data, _wipe(sim)
    assert task.erased.shape == (N_CELLS,) and not task.erased.any()
    table = m.geom("table")
    assert table.friction[0] == pytest.approx(TABLE_FRICTION[0])
    for i in range(N_CELLS):
        g = m.geom(f"marker_{i}")
        assert g.contype[0] == 0 and g.conaffinity[0] == 0
        assert d.geom_xpos[g.id][:2] == pytest.approx(task.cell_centers[i], abs=1e-9)
        assert d.geom_xpos[g.id][2] == pytest.approx(task.params.table_height, abs=2e-3)
    # Cells are CELL_SIZE apart, rows along +x and columns along +y.
    c = task.cell_centers.reshape(MARKER_ROWS, MARKER_COLS, 2)
    assert np.allclose(np.diff(c[:, :, 0], axis=0), CELL_SIZE)
    assert np.allclose(np.diff(c[:, :, 1], axis=1), CELL_SIZE)


@pytest.mark.parametrize("variation, seed", [("seen", 0), ("unseen", 2), ("unseen", 1)])
def test_holding_still_for_one_second_is_quiet(variation, seed):
    sim = Simulation("wipe_table", variation=variation, seed=seed)
    m, d, task = sim.model, sim.data, _wipe(sim)
    palm_start = d.site_xpos[m.site("right_palm").id].copy()
    for _ in range(500):
        sim.step()
    assert sum(d.warning[i].number for i in range(len(d.warning))) == 0
    assert task.table_contacts(sim.contacts) == []  # nothing of the robot touches the table
    palm = d.site_xpos[m.site("right_palm").id]
    # The default hold gains let the arm and torso sag a little under gravity, no more.
    assert np.linalg.norm(palm - palm_start) < 0.04
    # The palm starts raised above the top, over the marker region.
    assert 0.03 < palm[2] - task.params.table_height < 0.10
    lo, hi = task.cell_centers.min(axis=0) - 0.05, task.cell_centers.max(axis=0) + 0.05
    assert (lo <= palm[:2]).all() and (palm[:2] <= hi).all()
    s = sim.task_status()
    assert not s.done and s.metrics["erased_fraction"] == 0.0 and not s.stages["contact"]


# -- driving the hand ------------------------------------------------------------------
class _HandDriver:
    """Soft right arm (PD kp 2 N m/rad, gravity compensated) with a wrench on the hand:
    down force [N] along -z and a horizontal spring (300 N/m, 20 N s/m) to a moving xy target."""

    def __init__(self, sim: Simulation) -> None:
        self.sim = sim
        m = sim.model
        self.body = m.body(HAND_BODY).id
        self.arm = np.array([UPPER_BODY_JOINTS.index(j) for j in RIGHT_ARM_JOINTS])
        self.dofs = np.array([m.joint(j).dofadr[0] for j in RIGHT_ARM_JOINTS])
        self.kp = DEFAULT_HOLD_KP.copy()
        self.kd = DEFAULT_HOLD_KD.copy()
        self.kp[self.arm] = 2.0
        self.kd[self.arm] = 0.5
        self.q_d = sim.upper_qpos()
        self.xy0 = sim.data.xipos[self.body, :2].copy()
        self.contacts: list[tuple[np.ndarray, float]] = []  # (contact point, normal force) while in band

    def run(self, seconds: float, down: float | Callable[[float], float], xy_of_t) -> None:
        sim, d, b = self.sim, self.sim.data, self.body
        n = int(round(seconds / sim.control_dt))
        for k in range(n):
            t = k * sim.control_dt
            tau = np.zeros(len(UPPER_BODY_JOINTS))
            tau[self.arm] = d.qfrc_bias[self.dofs]
            sim.set_upper_command(MotorCommand(self.q_d, np.zeros_like(self.q_d), self.kp, self.kd, tau))
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(sim.model, d, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
            e = xy_of_t(t) - d.xipos[b, :2]
            f_down = down(t) if callable(down) else down
            d.xfrc_applied[b, :3] = [300 * e[0] - 20 * vel[3], 300 * e[1] - 20 * vel[4], -f_down]
            sim.step()
            for g, pos, f in _wipe(sim).table_contacts(sim.contacts):
                if g == sim.model.geom("right_hand_collision").id:
                    self.contacts.append((pos[:2].copy(), float(f[0])))


def _ramp(final: float, start: float = 0.0, seconds: float = 0.6):
    """Down force growing from `start` to `final` over `seconds` (a gentle touch-down)."""
    return lambda t: start + (final - start) * min(1.0, t / seconds)


def test_pressing_about_15_N_while_sliding_erases_the_cells_under_the_path():
    sim = Simulation("wipe_table", seed=0)
    hand = _HandDriver(sim)
    x0, y0 = hand.xy0
    # Land and settle at 15 N, then drag the hand 8 cm along -y at 5 cm/s.
    hand.run(1.0, _ramp(15.0), lambda t: np.array([x0, y0]))
    settled = _wipe(sim).erased.copy()
    hand.contacts.clear()
    hand.run(2.0, 15.0, lambda t: np.array([x0, y0 - min(0.08, 0.05 * t)]))
    s = sim.task_status()
    task = _wipe(sim)
    assert ERASE_FORCE_BAND[0] <= s.metrics["normal_force"] <= ERASE_FORCE_BAND[1]
    assert s.stages["contact"] and s.stages["wiping_force"] and s.stages["first_erased"]
    assert s.failure is None
    newly = task.erased & ~settled
    assert newly.sum() >= 2
    # Every cell that the in-band contact point passed through is erased ...
    pts = np.array([p for p, fn in hand.contacts if ERASE_FORCE_BAND[0] <= fn <= ERASE_FORCE_BAND[1]])
    assert len(pts) > 100
    inside = np.all(np.abs(task.cell_centers[:, None, :] - pts[None, :, :]) <= CELL_SIZE / 2 - 1e-3, axis=2)
    crossed = inside.any(axis=1)
    assert crossed.sum() >= 2
    assert task.erased[crossed].all()
    # ... and nothing away from the contact points is.
    gap = np.maximum(np.abs(task.cell_centers[:, None, :] - pts[None, :, :]) - CELL_SIZE / 2, 0.0)
    near = (np.hypot(gap[..., 0], gap[..., 1]) <= WIPE_RADIUS + 1e-3).any(axis=1)
    assert not (newly & ~near).any()
    assert task.erased.sum() < N_CELLS // 2
    # The table's friction is what the hand feels (priority over the robot capsules').
    d = sim.data
    fr = [
        d.contact[i].friction[0]
        for i in range(d.ncon)
        if sim.model.geom("table").id in (d.contact[i].geom1, d.contact[i].geom2)
    ]
    assert fr and np.allclose(fr, TABLE_FRICTION[0])


def test_light_touch_while_sliding_erases_nothing():
    sim = Simulation("wipe_table", seed=0)
    hand = _HandDriver(sim)
    x0, y0 = hand.xy0
    # 2.5 N of push leaves about 1 N on the table once the soft arm's PD takes its share.
    hand.run(1.0, 2.5, lambda t: np.array([x0, y0]))
    assert hand.contacts, "the hand should rest on the table"
    speeds = []
    for k in range(6):
        hand.run(0.25, 2.5, lambda t, k=k: np.array([x0, y0 - min(0.06, 0.05 * (t + 0.25 * k))]))
        speeds.append(_wipe(sim).slide_speed)
    s = sim.task_status()
    forces = [fn for _, fn in hand.contacts]
    assert s.stages["contact"]
    assert 0.0 < max(forces[-500:]) < 2.0  # about 1 N, far under the band
    assert max(speeds) > 0.02  # it did slide
    assert abs(sim.data.xipos[hand.body, 1] - y0) > 0.03
    assert not _wipe(sim).erased.any() and not s.stages["wiping_force"]


def test_pressing_in_band_without_sliding_erases_nothing():
    sim = Simulation("wipe_table", seed=0)
    hand = _HandDriver(sim)
    x0, y0 = hand.xy0
    # Touch down gently, then grow the force to 15 N while the hand stays put.
    hand.run(1.2, _ramp(1.0, 1.0, 0.1), lambda t: np.array([x0, y0]))
    xy = sim.data.xipos[hand.body, :2].copy()
    hand.run(1.5, _ramp(15.0, 1.0, 0.8), lambda t: xy)
    s = sim.task_status()
    assert s.stages["wiping_force"]
    assert ERASE_FORCE_BAND[0] <= s.metrics["normal_force"] <= ERASE_FORCE_BAND[1]
    assert not _wipe(sim).erased.any()


def test_very_large_push_fails_with_excessive_force():
    sim = Simulation("wipe_table", seed=0)
    hand = _HandDriver(sim)
    x0, y0 = hand.xy0
    hand.run(0.6, _ramp(200.0, 5.0, 0.3), lambda t: np.array([x0, y0]))
    s = sim.task_status()
    assert s.failure == FAILURE_FORCE and s.done and not s.success
    assert s.metrics["max_force"] > EXCESSIVE_FORCE


def test_a_single_step_spike_is_not_a_failure():
    sim = Simulation("wipe_table", seed=0)
    hand = _HandDriver(sim)
    x0, y0 = hand.xy0
    hand.run(1.0, 2.5, lambda t: np.array([x0, y0]))
    # A 10 ms blow of 300 N: an impact well over the bound, shorter than EXCESSIVE_FORCE_TICKS.
    hand.run(0.01, 300.0, lambda t: np.array([x0, y0]))
    hand.run(0.3, 2.5, lambda t: np.array([x0, y0]))
    s = sim.task_status()
    assert s.metrics["max_force"] > EXCESSIVE_FORCE
    assert s.failure is None


def test_hot_arm_motor_fails_with_motor_overheated():
    sim = Simulation("wipe_table", seed=0)
    sim.step()
    assert sim.task_status().failure is None
    sim.thermal.temperature[:] = 95.0
    assert sim.task_status().failure == FAILURE_OVERHEAT
    sim.step()
    s = sim.task_status()
    assert s.failure == FAILURE_OVERHEAT and s.done
    assert s.metrics["max_arm_temperature"] >= 90.0


def test_success_at_ninety_percent_erased():
    sim = Simulation("wipe_table", seed=0)
    task = _wipe(sim)
    need = int(np.ceil(0.9 * N_CELLS))
    task.erased[: need - 1] = True
    s = sim.task_status()
    assert not s.success and s.stages["half_erased"]
    task.erased[:need] = True
    s = sim.task_status()
    assert s.success and s.done and s.failure is None
    assert s.metrics["erased_fraction"] >= 0.9
    sim.reset()
    assert not _wipe(sim).erased.any() and not sim.task_status().success
