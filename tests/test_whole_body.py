"""The whole-body stand-in: crouching, holding still under arm loads, base motion."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.sim.simulation import DEFAULT_HOLD_KD, DEFAULT_HOLD_KP, Simulation
from hmc_app.sim.whole_body import WholeBodyCommand
from tests.conftest import EmptyScene, run

J = {j: i for i, j in enumerate(UPPER_BODY_JOINTS)}


def _feet_on_floor(sim: Simulation) -> bool:
    m, d = sim.model, sim.data
    floor = m.geom("floor").id
    sides = set()
    for c in d.contact[: d.ncon]:
        for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
            if other == floor:
                name = m.body(m.geom_bodyid[g]).name
                if "ankle_roll" in name:
                    sides.add(name.split("_")[0])
    return sides == {"left", "right"}


def test_crouch_lets_the_palm_reach_a_drawer_handle_height():
    sim = Simulation(EmptyScene(whole_body=WholeBodyCommand(base_height=0.55, waist_pitch=0.5)))
    q = sim.upper_qpos()
    q[J["right_shoulder_pitch_joint"]] = -0.5
    q[J["right_elbow_joint"]] = 0.6
    sim.set_upper_command(MotorCommand.hold(q, kp=DEFAULT_HOLD_KP, kd=DEFAULT_HOLD_KD))
    run(sim, 1.5)
    palm = sim.data.site("right_palm").xpos
    assert sim.data.qpos[2] == pytest.approx(0.55, abs=0.01)
    assert palm[2] < 0.46 and palm[0] > 0.2, palm
    assert _feet_on_floor(sim)


def test_height_command_is_tracked_smoothly_from_standing():
    sim = Simulation(EmptyScene())
    sim.set_whole_body(WholeBodyCommand(base_height=0.6))
    heights = []
    run(sim, 1.5, lambda s: heights.append(s.data.qpos[2]))
    assert heights[-1] == pytest.approx(0.6, abs=0.01)
    assert np.max(np.abs(np.diff(heights))) / sim.control_dt < 0.4  # no jump: rate-limited
    assert _feet_on_floor(sim)


@pytest.mark.parametrize("direction", [+1.0, -1.0])
def test_robot_holds_steady_while_arms_push_and_pull_30n(direction):
    sim = Simulation(EmptyScene(whole_body=WholeBodyCommand(base_height=0.6, waist_pitch=0.3)))
    run(sim, 0.5)
    pelvis0 = sim.data.qpos[:3].copy()
    hands = [sim.model.body(f"{s}_wrist_yaw_link").id for s in ("left", "right")]

    def push(s):
        for b in hands:
            s.data.xfrc_applied[b, :3] = [direction * 30.0, 0.0, 0.0]

    run(sim, 1.5, push)
    moved = np.linalg.norm(sim.data.qpos[:3] - pelvis0)
    tilt = 2 * np.arccos(min(1.0, abs(sim.data.qpos[3])))
    assert moved < 0.02, f"pelvis moved {moved * 100:.1f} cm"
    assert tilt < np.deg2rad(3)
    assert _feet_on_floor(sim)


def test_base_velocity_moves_the_robot_forward_and_turns_it():
    sim = Simulation(EmptyScene())
    sim.set_whole_body(WholeBodyCommand(vx=0.2, yaw_rate=0.3))
    run(sim, 2.0)
    d = sim.data
    assert 0.25 < np.hypot(d.qpos[0], d.qpos[1]) < 0.45
    yaw = 2 * np.arctan2(d.qpos[6], d.qpos[3])
    assert yaw == pytest.approx(0.6, abs=0.08)
    assert d.qpos[2] > 0.7


@pytest.mark.parametrize("field,value", [("base_height", 0.3), ("vx", 2.0), ("waist_pitch", 1.0), ("yaw_rate", np.nan)])
def test_out_of_range_whole_body_command_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        WholeBodyCommand(**{field: value})
