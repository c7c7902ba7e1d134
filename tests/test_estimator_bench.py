"""`hmc bench estimator` and the contact-normal ground truth it reads, on real task contact."""

import math

import numpy as np

from hmc_app.bench.estimator_bench import CONTACT_FORCE, bench_estimator, format_estimator_bench, rest_bias
from hmc_app.vocabulary import PalmWrenchSolve


def test_the_contact_normal_of_a_palm_pressing_on_the_table_points_up_into_the_hand():
    from hmc_app.demos.demos import run_episode

    seen: list[np.ndarray] = []
    holder = {}

    def listener(rec) -> None:
        f = rec.palm_force_truth[1]
        if np.linalg.norm(f) > 5.0:
            n = holder["session"].sim.palm_contact_normals()[1]
            seen.append(n)
            # the table pushes the hand up: the force on the hand has a positive normal component
            assert n @ f > 0

    run_episode(
        "wipe_table",
        "multi",
        "seen",
        0,
        max_time=6.0,
        listener=listener,
        on_session=lambda s: holder.__setitem__("session", s),
    )
    assert len(seen) > 100
    normals = np.array(seen)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert np.median(normals[:, 2]) > 0.95  # the table top is horizontal


def test_the_benchmark_measures_a_squeeze_and_the_bias_at_rest():
    rows = bench_estimator(["lift_bottle"], kinds=["multi"], variations=["seen"], seeds=1, max_time=4.0)
    assert {r.hand for r in rows} == {"left", "right"}
    for r in rows:
        assert r.contact_ticks > 100 and r.mean_force > CONTACT_FORCE
        for v in (r.median_rel_error, r.p90_rel_error, r.median_normal_error, r.median_sigma_min):
            assert math.isfinite(v) and v >= 0
        assert r.pressing_ticks == 0 and math.isnan(r.setpoint)  # the squeeze is Cartesian impedance
    rest = rest_bias(["lift_bottle"])
    assert all(0 <= b < 1.0 for b in rest[0].bias)
    text = format_estimator_bench(rows, rest)
    assert "| lift_bottle | multi | seen | 0 | left |" in text and "Bias at rest" in text


#: The floors the estimate must meet in task contact (median and 90th percentile relative
#: error of the force vector, median error along the contact normal [N]).
FLOORS = (0.15, 0.35, 2.0)


def _meets_floors(row) -> bool:
    measured = (row.median_rel_error, row.p90_rel_error, row.median_normal_error)
    return all(value <= floor for value, floor in zip(measured, FLOORS))


def test_the_wipe_presses_what_it_is_told_and_the_estimate_meets_its_floors():
    """The scripted multi-expert wipe, seen and unseen, through its crouch, press and first
    raster line (to its inner end, where a straight-ahead wrist pressed on the thigh):
    no self-contact, the estimate within its floors, and under hybrid control the simulator's
    normal force within 15 % of the 15 N set-point."""
    rows = bench_estimator(["wipe_table"], kinds=["multi"], max_time=8.0)
    assert {r.variation for r in rows} == {"seen", "unseen"}
    for r in rows:
        where = f"{r.variation}: {r}"
        assert r.contact_ticks > 1500 and r.self_contact_share == 0.0, where
        assert _meets_floors(r), where
        assert r.pressing_ticks > 1500 and abs(r.true_normal - r.setpoint) <= 0.15 * r.setpoint, where


def test_the_joint_solve_reads_the_wipes_pressing_force_that_the_arm_only_solve_misses():
    """The same press from the task's standing posture, before the crouch lowers the
    shoulders: the arm is near straight (its 6 x 7 solve nearly singular), the arm-only
    solve misses most of the force, the joint solve (all 17 residuals, the waist's
    included, with a force prior) reads it."""
    import hmc_app.demos.wipe_table_expert as wipe

    def run(solve: PalmWrenchSolve):
        # Standing, the palm does not come within the approach's 1.5 cm, so the approach ends
        # on its timeout (4.5 s) and the press follows: 2.5 s of it.
        (row,) = bench_estimator(["wipe_table"], kinds=["multi"], variations=["seen"], max_time=7.0, solve=solve)
        return row

    crouch = wipe.CROUCH
    wipe.CROUCH = 0.0
    try:
        joint, arm_only = run("joint"), run("arm")
    finally:
        wipe.CROUCH = crouch
    assert joint.contact_ticks > 500 and joint.median_sigma_min < 0.01  # the singular band
    assert joint.self_contact_share == 0.0
    assert joint.median_rel_error < 0.15 and joint.median_normal_error < 2.0
    assert joint.median_rel_error < arm_only.median_rel_error / 3


def test_the_bimanual_squeeze_keeps_its_elbows_off_the_torso_and_meets_the_floors():
    """The whole episode, both hands: the hands turned inward keep the elbows off the
    torso's sides, so the squeeze, the lift and the hold are read within the floors."""
    rows = bench_estimator(["lift_bottle"], kinds=["multi"], variations=["seen"])
    assert {r.hand for r in rows} == {"left", "right"}
    for r in rows:
        assert r.success and r.self_contact_share == 0.0 and _meets_floors(r), r


def test_the_hooked_pull_on_the_drawer_handle_is_read_up_to_the_observers_lag():
    """The scripted multi-expert drawer (seen seed 0): the hand brushes the drawer front and
    the cabinet top with its wrist bent to its limits, hooks the handle, breaks the latch and
    pulls. Against the true force low-passed as the observer low-passes it, the estimate is
    within 5 % (median): the contact model is right, the wrist's stops are not read as
    force. Against the true force itself, the median is within the floor; what is left is
    the observer's bandwidth (a latch that lets go, a hand that bounces on the bar)."""
    (row,) = bench_estimator(["open_drawer"], kinds=["multi"], variations=["seen"], seeds=1)
    assert row.success and row.contact_ticks > 1000 and row.self_contact_share == 0.0, row
    assert row.median_lag_free_error <= 0.05, row
    assert row.median_rel_error <= FLOORS[0] and row.median_normal_error <= FLOORS[2], row


def test_a_hand_hooking_the_drawer_handle_does_not_make_and_break_contact_every_step():
    """The unseen drawer (seed 0) whose hand brushes and hooks the handle with 5-30 N. With
    MuJoCo's default contact impedance the true force jumped between 0 and 5-8 N from one
    2 ms step to the next, so 40 % of its contact ticks came within 24 ms of a tick without
    contact, where no observer of finite bandwidth can follow; the hands' soft skin makes a
    contact that begins and ends smoothly. Over the whole episode, the estimate then meets
    the floors (median, 90th percentile, normal error)."""
    from hmc_app.demos.demos import run_episode
    from hmc_app.geometry import quaternion_wxyz_to_matrix

    truth: list[np.ndarray] = []
    estimate: list[np.ndarray] = []

    def listener(rec) -> None:
        truth.append(rec.palm_force_truth[1].copy())
        estimate.append(quaternion_wxyz_to_matrix(rec.state.imu_quat) @ rec.palm_wrench_estimate[1, :3])

    result = run_episode("open_drawer", "multi", "unseen", 0, listener=listener)
    assert result.success
    force = np.linalg.norm(truth, axis=1)
    contact = force > CONTACT_FORCE
    since_free = np.zeros(len(force), dtype=int)  # ticks since the last tick without contact
    for i in range(1, len(force)):
        since_free[i] = 0 if force[i] < 0.5 else since_free[i - 1] + 1
    flicker = float(np.mean(since_free[contact] <= 12))
    assert contact.sum() > 1000 and flicker < 0.05, (int(contact.sum()), flicker)
    rel = np.linalg.norm(np.array(estimate) - np.array(truth), axis=1)[contact] / force[contact]
    assert np.median(rel) <= FLOORS[0] and np.percentile(rel, 90) <= FLOORS[1], (np.median(rel), np.percentile(rel, 90))


def test_a_reach_that_jams_the_elbow_into_the_torso_is_flagged_as_unreliable():
    """The unseen drawer whose reach rams the drawer front (seed 1): the elbow is pressed
    into the torso, a second contact no palm-wrench solve separates, and the estimate is off
    by a third or more. The robot's own self-contact check flags those contact ticks (the
    page says "unreliable" there); in the episode that succeeds it flags none."""
    rows = bench_estimator(["open_drawer"], kinds=["multi"], variations=["unseen"], seeds=2)
    ok, jam = sorted(rows, key=lambda r: r.seed)
    assert ok.success and ok.flagged_share == 0.0, ok
    assert ok.median_rel_error_unflagged == ok.median_rel_error, ok
    assert not jam.success and jam.self_contact_share > 0.5 and jam.median_rel_error > 0.3, jam
    assert jam.flagged_share >= jam.self_contact_share, jam
