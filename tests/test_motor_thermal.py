"""The motor winding model against its closed-form solution."""

import numpy as np

from hmc_app.sim.motor_thermal import MotorThermalModel, ThermalParams


def test_a_held_torque_heats_each_winding_as_the_first_order_law_says():
    p = ThermalParams()
    limits = np.array([25.0, 88.0, 139.0])
    model = MotorThermalModel(limits, p)
    tau = np.array([25.0, -20.0, 0.0])  # the first at its peak, the second below continuous, the third idle
    dt, steps = 0.002, 6000  # 12 s
    for _ in range(steps):
        model.step(tau, dt)
    rise = p.rise_at_continuous * (tau / (p.continuous_fraction * limits)) ** 2
    want = p.ambient + rise * (1.0 - np.exp(-steps * dt / p.time_constant))
    np.testing.assert_allclose(model.temperature, want, rtol=0, atol=1e-9)
    # the docstring's figure: the peak torque passes 90 deg C after about 11 s, the others never
    assert model.overheated().tolist() == [True, False, False]
    t_over = -p.time_constant * np.log(1.0 - (p.overheat - p.ambient) / rise[0])
    assert 10.5 < t_over < 11.5
    model.reset()
    np.testing.assert_array_equal(model.temperature, p.ambient)
