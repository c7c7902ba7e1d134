"""Statistics that can separate two rows: spread over training seeds, and paired
differences with a bootstrap interval.

An outcome table is, per training seed s, the outcome y[s][k] of each trial seed k (1 or
0 for success, or a stage flag, or a final metric). Every variant is evaluated on the same
trial seeds with the same training seeds, so two variants' outcomes pair up on (s, k).

* `spread`: the rate per training seed r_s = mean_k y[s][k], their mean and their sample
  standard deviation (n - 1 in the denominator; 0 for one seed).
* `paired_difference`: the mean over seeds of mean_k (a[s][k] - b[s][k]) and its 95 %
  percentile interval under a two-level bootstrap: resample the training seeds with
  replacement, then within each drawn seed its trials with replacement. The interval
  covers both sources of chance, the training run and the scene draw. The generator is
  seeded, so a report is the same every time it is made from the same trials.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Outcomes", "Spread", "spread", "Difference", "paired_difference", "RESAMPLES"]

#: Bootstrap resamples of `paired_difference`.
RESAMPLES = 4000

#: Per training seed, per trial seed, the outcome.
Outcomes = dict[int, dict[int, float]]


@dataclass(frozen=True)
class Spread:
    """per_seed: the rate per training seed (seed order); mean, sd: over them; trials: the
    trials per seed (the fewest, when they differ)."""

    per_seed: tuple[float, ...]
    mean: float
    sd: float
    trials: int


def spread(outcomes: Outcomes) -> Spread | None:
    """Mean and spread over training seeds of the per-seed rate (None: no trials)."""
    rates = [float(np.mean(list(t.values()))) for _, t in sorted(outcomes.items()) if t]
    if not rates:
        return None
    sd = float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0
    return Spread(tuple(rates), float(np.mean(rates)), sd, min(len(t) for t in outcomes.values() if t))


@dataclass(frozen=True)
class Difference:
    """mean: the paired mean difference; low, high: its 95 % bootstrap interval; seeds,
    pairs: how many training seeds and (seed, trial) pairs it rests on."""

    mean: float
    low: float
    high: float
    seeds: int
    pairs: int

    @property
    def separates(self) -> bool:
        """The interval excludes zero."""
        return self.low > 0 or self.high < 0


def paired_difference(a: Outcomes, b: Outcomes, *, resamples: int = RESAMPLES, seed: int = 0) -> Difference | None:
    """a - b over the (training seed, trial seed) pairs both have (None: none)."""
    diffs = []
    for s in sorted(set(a) & set(b)):
        common = sorted(set(a[s]) & set(b[s]))
        if common:
            diffs.append(np.array([a[s][k] - b[s][k] for k in common], dtype=float))
    if not diffs:
        return None
    mean = float(np.mean([d.mean() for d in diffs]))
    rng = np.random.default_rng(seed)
    n = len(diffs)
    picks = rng.integers(0, n, size=(resamples, n))
    means = np.zeros((resamples, n))
    for j in range(n):  # column j: the j-th draw of a seed, then its trials
        for i, d in enumerate(diffs):
            rows = picks[:, j] == i
            if rows.any():
                draws = rng.integers(0, len(d), size=(int(rows.sum()), len(d)))
                means[rows, j] = d[draws].mean(axis=1)
    boot = means.mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    return Difference(mean, float(low), float(high), n, sum(len(d) for d in diffs))
