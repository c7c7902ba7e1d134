"""Random pushes on the hands during scripted demonstrations (DART-style disturbances).

A policy trained only on an expert's clean trajectories never sees a state off them, so a
small error of its own carries it where the data has no answer (the wipe's closed-loop
drift). Disturbing the demonstrations fixes the data, not the policy: the expert's labels
stay its own (absolute palm targets, profiles and weights, with its free-space correction
still closing the loop), while the pushed robot visits the states around the trajectory
and the controller brings it back. The recordings therefore hold off-nominal states
labelled with the way back (Laskey et al., "DART", 2017, inject the noise into the
executed action; a push on the body is the physical version of the same thing, and it
needs no change to what is recorded).

Schedule: push starts form a Poisson process of `PushConfig.rate` [1/s] from
`PushConfig.start` [s] on; each push lasts `PushConfig.duration` [s] with a half-sine
profile, F(t) = F_peak sin(pi (t - t_0) / duration), on one hand (`PushConfig.hands`;
with both, each push picks one at random), in a direction uniform on the sphere, with
F_peak uniform in [0.5, 1] x `PushConfig.force` [N]. Pushes do not overlap on a hand.
Everything is drawn once per episode from `numpy.random.default_rng([seed, PUSH_STREAM])`,
independent of the task's randomizer and of the expert's perception noise, so the same
seed gives the same scene, the same perception error and the same pushes.

The force acts through the centre of mass of the body that carries the palm site
(`Simulation.apply_external_force`); the robot's force estimator feels it as a real push
would, through the joint torques.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import PALM_SITES

__all__ = ["PushConfig", "HandPushes", "PUSH_STREAM", "HANDS"]

#: Second element of the pushes' seed sequence (the expert's noise uses NOISE_STREAM).
PUSH_STREAM = 0x9A5B
#: `PushConfig.hands` values -> indices into PALM_SITES (left 0, right 1).
HANDS: dict[str, tuple[int, ...]] = {"left": (0,), "right": (1,), "both": (0, 1)}


@dataclass(frozen=True)
class PushConfig:
    """force: peak force of a push [N] (0: no pushes); rate: mean pushes per second;
    duration: length of one push [s]; start: no push before this time [s]; hands: "left",
    "right" or "both"."""

    force: float = 0.0
    rate: float = 0.5
    duration: float = 0.3
    start: float = 1.0
    hands: str = "both"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.force) and 0.0 <= self.force <= 100.0):
            raise ConfigError(f"push force (--push-force) must be in [0, 100] N, got {self.force}")
        if not (np.isfinite(self.rate) and 0.0 < self.rate <= 10.0):
            raise ConfigError(f"push rate (--push-rate) must be in (0, 10] per second, got {self.rate}")
        if not (np.isfinite(self.duration) and 0.01 <= self.duration <= 5.0):
            raise ConfigError(f"push duration (--push-duration) must be in [0.01, 5] s, got {self.duration}")
        if not (np.isfinite(self.start) and self.start >= 0.0):
            raise ConfigError(f"push start must be a non-negative time [s], got {self.start}")
        if self.hands not in HANDS:
            raise ConfigError(f"push hands (--push-hands) must be one of {', '.join(HANDS)}, got {self.hands!r}")

    @property
    def enabled(self) -> bool:
        return self.force > 0.0


class HandPushes:
    """The pushes of one episode, drawn up to `horizon` [s] (see the module docstring).

    `pushes` holds (t_0 [s], hand index, peak force vector [N], world frame) per push, in
    time order; `forces(t)` gives the (2, 3) force on (left, right) at time t."""

    def __init__(self, config: PushConfig, seed: int, horizon: float) -> None:
        self.config = config
        rng = np.random.default_rng([int(seed), PUSH_STREAM])
        self.pushes: list[tuple[float, int, np.ndarray]] = []
        if not config.enabled:
            return
        hands = HANDS[config.hands]
        busy_until = {h: -np.inf for h in hands}
        t = config.start
        while True:
            t += rng.exponential(1.0 / config.rate)
            if t >= horizon:
                break
            hand = int(hands[rng.integers(len(hands))])
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            peak = config.force * rng.uniform(0.5, 1.0) * direction
            if t < busy_until[hand]:
                continue  # no overlap on one hand: the draw is spent, the push is dropped
            busy_until[hand] = t + config.duration
            self.pushes.append((float(t), hand, peak))

    def forces(self, t: float) -> np.ndarray:
        """Force on each hand at time t [N], shape (2, 3): (left, right), world frame."""
        out = np.zeros((2, 3))
        d = self.config.duration
        for t0, hand, peak in self.pushes:
            if t0 > t:
                break
            if t < t0 + d:
                out[hand] += np.sin(np.pi * (t - t0) / d) * peak
        return out

    def started_between(self, t_a: float, t_b: float) -> list[tuple[float, int, np.ndarray]]:
        """The pushes that start in (t_a, t_b]."""
        return [p for p in self.pushes if t_a < p[0] <= t_b]

    @staticmethod
    def body_names(model) -> tuple[str, str]:
        """Names of the bodies that carry the (left, right) palm sites of `model`."""
        return tuple(model.body(model.site(s).bodyid[0]).name for s in PALM_SITES)
