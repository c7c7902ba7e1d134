"""The simulator's contact table against MuJoCo's own contact queries, in task contact."""

import mujoco
import numpy as np

from hmc_app.demos.demos import run_episode
from hmc_app.sim.contacts import ContactTable, contact_force, contacts_between


def _check_table(model: mujoco.MjModel, data: mujoco.MjData, table: ContactTable, robot: np.ndarray) -> int:
    """Every row of `table` against mj_contactForce and contacts_between; returns the rows."""
    every = np.ones(model.ngeom, dtype=bool)
    idx, _ = contacts_between(data, every, every)
    np.testing.assert_array_equal(table.index, idx)  # the active contacts, in MuJoCo's order
    np.testing.assert_array_equal(table.geom, data.contact.geom[idx])
    for k, i in enumerate(idx):
        f = contact_force(model, data, i)
        np.testing.assert_array_equal(table.force[k], f)
        frame = data.contact.frame[i].reshape(3, 3)
        np.testing.assert_allclose(table.force_world[k], frame.T @ f, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(table.pos[k], data.contact.pos[i])
    # a query between two sets: the same contacts and A-side geoms as contacts_between
    rows, a_geom, sides = table.between(robot, ~robot)
    want_idx, want_geom = contacts_between(data, robot, ~robot)
    np.testing.assert_array_equal(table.index[rows], want_idx)
    np.testing.assert_array_equal(a_geom, want_geom)
    np.testing.assert_array_equal(sides, np.where(data.contact.geom[want_idx, 1] == want_geom, 1.0, -1.0))
    # sums and a yes/no over the same contacts, from MuJoCo's own forces
    forces = [contact_force(model, data, i) for i in want_idx]
    assert table.normal_sum(robot, ~robot) == sum((abs(f[0]) for f in forces), 0.0)
    np.testing.assert_allclose(table.magnitude_sum(robot, ~robot), sum(np.linalg.norm(f) for f in forces), atol=1e-9)
    assert table.touches(robot, ~robot) == (len(want_idx) > 0) and not table.touches(robot, np.zeros_like(robot))
    return len(idx)


def test_the_contact_table_reads_what_mujoco_reports_while_squeezing_a_bottle():
    checked = []
    holder = {}

    def listener(rec) -> None:
        sim = holder["session"].sim
        if rec.tick % 50 == 0 or np.linalg.norm(rec.palm_force_truth) > 3.0 and rec.tick % 5 == 0:
            robot = sim.model.body_rootid[sim.model.geom_bodyid] == sim.model.body("pelvis").id
            checked.append(
                (_check_table(sim.model, sim.data, sim.contacts, robot), np.linalg.norm(rec.palm_force_truth))
            )

    run_episode(
        "lift_bottle",
        "multi",
        "seen",
        0,
        max_time=3.5,
        listener=listener,
        on_session=lambda s: holder.update(session=s),
    )
    assert len(checked) > 50
    assert max(f for _, f in checked) > 5.0  # the hands did squeeze the bottle
    assert np.median([n for n, _ in checked]) > 4  # the feet stand on the floor


def test_a_pyramidal_cone_reads_mujocos_converted_forces():
    from hmc_app.sim.simulation import Simulation

    sim = Simulation("open_drawer")
    sim.model.opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    sim.contacts = table = ContactTable(sim.model)
    sim._context.contacts = table
    for _ in range(50):
        sim.step()
    robot = sim.model.body_rootid[sim.model.geom_bodyid] == sim.model.body("pelvis").id
    assert _check_table(sim.model, sim.data, table, robot) > 4
