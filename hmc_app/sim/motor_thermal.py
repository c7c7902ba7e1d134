"""First-order thermal model of the G1's joint motors.

Each winding is one thermal mass with a resistance to ambient:

    C dT/dt = P(tau) - (T - T_ambient) / R,     P(tau) = k tau^2  (copper loss)

written with the time constant tau_th = R C and the steady-state rise at the motor's
continuous torque, dT_cont = k R tau_cont^2:

    dT/dt = ( dT_cont (tau / tau_cont)^2 - (T - T_ambient) ) / tau_th

Parameters (documented guesses in the range of small BLDC joint motors): ambient 25 deg C,
continuous torque 40 % of the peak limit, dT_cont = 60 K, tau_th = 60 s, over-temperature
at 90 deg C (Unitree motors report winding temperature and protect near there). Holding
the peak torque of a motor therefore heats it past the limit in about 11 s, while torques
below 40 % of the peak never reach it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from hmc_app.errors import ConfigError

__all__ = ["ThermalParams", "MotorThermalModel"]


@dataclass(frozen=True)
class ThermalParams:
    """ambient [deg C], continuous_fraction of the peak torque [-], rise_at_continuous [K],
    time_constant [s], overheat [deg C]."""

    ambient: float = 25.0
    continuous_fraction: float = 0.4
    rise_at_continuous: float = 60.0
    time_constant: float = 60.0
    overheat: float = 90.0

    def __post_init__(self) -> None:
        if not 0 < self.continuous_fraction <= 1:
            raise ConfigError("ThermalParams.continuous_fraction must lie in (0, 1]")
        if self.time_constant <= 0 or self.rise_at_continuous <= 0:
            raise ConfigError("ThermalParams.time_constant and rise_at_continuous must be positive")
        if self.overheat <= self.ambient:
            raise ConfigError("ThermalParams.overheat must exceed ambient")


class MotorThermalModel:
    """Winding temperatures of a set of motors, integrated with exact first-order steps."""

    def __init__(self, torque_limits: np.ndarray, params: ThermalParams = ThermalParams()) -> None:
        self.params = params
        self._tau_cont = params.continuous_fraction * np.asarray(torque_limits, dtype=float)
        self.temperature = np.full(len(self._tau_cont), params.ambient)
        self._dt, self._alpha = 0.0, 0.0

    def reset(self) -> None:
        self.temperature[:] = self.params.ambient

    def step(self, tau: np.ndarray, dt: float) -> None:
        """Advance by `dt` [s] with applied torques `tau` [N m] held over the step."""
        p = self.params
        if dt != self._dt:
            self._dt, self._alpha = dt, 1.0 - np.exp(-dt / p.time_constant)
        # in place: views of the temperature array stay valid
        _exact_step(
            self.temperature, np.asarray(tau, dtype=float), self._tau_cont, p.rise_at_continuous, p.ambient, self._alpha
        )

    def overheated(self) -> np.ndarray:
        """Boolean mask of motors at or above the over-temperature limit."""
        return self.temperature >= self.params.overheat


@njit(cache=True)
def _exact_step(temperature, tau, tau_cont, rise, ambient, alpha):
    """T += alpha (rise (tau / tau_cont)^2 + ambient - T), per motor, in place."""
    for i in range(temperature.shape[0]):
        x = tau[i] / tau_cont[i]
        temperature[i] += alpha * (x * x * rise + ambient - temperature[i])
