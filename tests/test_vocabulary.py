"""The shared names: one list each, and every registry and table agrees with it."""

import subprocess
import sys

from hmc_app import vocabulary as V


def test_every_registry_uses_the_shared_names_in_their_order():
    from hmc_app.control import EXPERTS as control_experts
    from hmc_app.dataset.action_layout import GROUPS
    from hmc_app.record import schema
    from hmc_app.robot.g1_constants import PALM_SITES
    from hmc_app.sim.tasks import TASKS, VARIATIONS

    assert control_experts == V.EXPERTS == schema.EXPERTS
    assert GROUPS[1:5] == V.EXPERTS
    assert tuple(TASKS) == V.TASK_NAMES
    assert VARIATIONS == V.VARIATIONS
    assert schema.HANDS == V.HANDS and PALM_SITES == V.PALM_SITES
    assert schema.CONTROL_STATUS["properties"]["weights"]["required"] == list(V.EXPERTS)


def test_the_task_scenes_and_the_robot_carry_the_shared_sites():
    from hmc_app.sim.simulation import Simulation

    sim = Simulation("lift_bottle")
    for site in V.PALM_SITES:
        assert sim.model.site(site).id >= 0


def test_the_vocabulary_imports_nothing_heavy():
    code = (
        "import sys, hmc_app.vocabulary; heavy = {'numpy', 'mujoco', 'torch', 'pinocchio', 'viser'} & set(sys.modules);"
        "print(sorted(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_a_palm_estimate_is_one_checked_value_of_solve_and_gain():
    """Recordings, datasets, checkpoints and the controller carry the estimate as one value:
    equal only when both parts agree, and refused with a one-line error when either is bad."""
    import pytest

    from hmc_app.control.meta_controller import MetaControllerConfig
    from hmc_app.errors import ConfigError
    from hmc_app.vocabulary import UNNAMED_ESTIMATE, PalmEstimate

    assert PalmEstimate("arm", 40.0) == UNNAMED_ESTIMATE != PalmEstimate("arm", 80.0)
    assert str(PalmEstimate("joint", 80.0)) == "the 'joint' solve at 80 1/s"
    for solve, gain in (("palm", 80.0), ("joint", 0.0), ("joint", float("nan")), ("joint", True)):
        with pytest.raises(ConfigError):
            PalmEstimate(solve, gain)  # type: ignore[arg-type]
    config = MetaControllerConfig().reading(UNNAMED_ESTIMATE)
    assert config.estimate == UNNAMED_ESTIMATE and config.palm_wrench_solve == "arm"
    with pytest.raises(ConfigError):
        MetaControllerConfig(observer_gain=-1.0)
