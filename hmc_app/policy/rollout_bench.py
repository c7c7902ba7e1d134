"""`hmc bench rollout`: evaluation throughput, one seeded trial per checkpoint.

A trial is `run_rollout` as `hmc eval` runs it (one process, torch on one thread): the same
500 Hz session as a scripted episode, the head camera rendered on the ticks a chunk is
predicted from, and the policy at 25 Hz. Reported per checkpoint: the simulated and wall
time of the trial (the checkpoint's loading not counted), its real-time factor, the
network's share of the wall time (`predict_chunk` calls and their total), and trials per
minute per core at that trial length.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["RolloutBenchRow", "bench_rollouts", "format_rollout_bench", "shipped_models"]


@dataclass(frozen=True)
class RolloutBenchRow:
    """model: the checkpoint folder's name; task; seed; success; duration [s simulated];
    wall [s]; predictions: network calls; predict_s: their total wall time [s]."""

    model: str
    task: str
    seed: int
    success: bool
    duration: float
    wall: float
    predictions: int
    predict_s: float

    @property
    def real_time_factor(self) -> float:
        return self.duration / self.wall

    @property
    def trials_per_minute(self) -> float:
        return 60.0 / self.wall


def shipped_models() -> list[tuple[str, Path]]:
    """(task, folder) of each checkpoint in the repository's models/, its task the one its
    folder's name ends with."""
    from hmc_app.vocabulary import TASK_NAMES

    root = Path(__file__).resolve().parents[2] / "models"
    found = sorted(p for p in root.iterdir() if (p / "config.json").is_file()) if root.is_dir() else []
    return [(t, p) for p in found for t in TASK_NAMES if p.name.endswith(t)]


def bench_rollouts(
    models: list[tuple[str, str | Path]] | None = None,
    *,
    seed: int = 1000,
    variation: str = "seen",
    max_seconds: float | None = None,
) -> list[RolloutBenchRow]:
    """One trial of each (task, checkpoint) (default: the shipped ones)."""
    import torch

    from hmc_app.policy.checkpoint import load_policy
    from hmc_app.policy.rollout import run_rollout

    torch.set_num_threads(1)  # as a worker of `hmc eval` runs
    rows = []
    for task, path in models or shipped_models():
        policy = load_policy(path)
        calls: list[float] = []
        predict = policy.predict_chunk

        def timed(*args: Any, _predict=predict, _calls=calls, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _predict(*args, **kwargs)
            finally:
                _calls.append(time.perf_counter() - t0)

        policy.predict_chunk = timed  # pyright: ignore[reportAttributeAccessIssue]
        t0 = time.perf_counter()
        r = run_rollout(policy, task, variation=variation, seed=seed, max_seconds=max_seconds)
        wall = time.perf_counter() - t0
        rows.append(RolloutBenchRow(Path(path).name, r.task, seed, r.success, r.duration, wall, len(calls), sum(calls)))
    return rows


def format_rollout_bench(rows: list[RolloutBenchRow]) -> str:
    lines = [
        "| model | task | seed | success | simulated (s) | wall (s) | real-time factor | network calls | network share "
        "| trials per minute per core |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r.model} | {r.task} | {r.seed} | {'yes' if r.success else 'no'} | {r.duration:.1f} | {r.wall:.1f} | "
            f"{r.real_time_factor:.2f}x | {r.predictions} | {100 * r.predict_s / r.wall:.0f} % | "
            f"{r.trials_per_minute:.2f} |"
        )
    return "\n".join(lines)
