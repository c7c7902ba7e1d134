"""Roll a trained policy out on a task scene

A policy checkpoint (a folder with `config.json`, `model.safetensors` and `meta.json`)
drives the simulated G1 through the HMC-Controller. Every 1/25 s it reads the head camera
and the proprioception (joint state, IMU, estimated palm wrenches) and predicts a chunk
of unified actions: palm and joint targets, one profile per expert, the router's blend
weights and the whole-body command. The episode runs until the task succeeds, fails, or
reaches `--max-seconds`. The example prints the outcome and writes the rollout as MCAP,
which example 03 can plot.

The default checkpoint is the shipped `models/hmc_lift_bottle`. A run of example 04
(`<out>/run/best`) works too.

Run:
    .venv/bin/python examples/05_roll_out_policy.py [--checkpoint models/hmc_lift_bottle] [--task lift_bottle]
        [--variation unseen] [--seed 3] [--max-seconds 10] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hmc_app.headless import use_egl_without_display

use_egl_without_display()

from hmc_app.policy import load_policy, run_rollout
from hmc_app.vocabulary import TASK_NAMES, VARIATIONS

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "hmc_lift_bottle"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED, help="policy checkpoint folder")
    parser.add_argument("--task", default="lift_bottle", choices=TASK_NAMES)
    parser.add_argument("--variation", default="seen", choices=VARIATIONS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="cut the episode after this much simulated time [s] (default: the task's limit)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for the rollout recording (default: a new temp dir)"
    )
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hmc_example_05_"))
    out.mkdir(parents=True, exist_ok=True)

    policy = load_policy(args.checkpoint)
    meta = json.loads((args.checkpoint / "meta.json").read_text())
    print(
        f"policy {args.checkpoint}: stage {meta.get('stage')}, step {meta.get('step')}, "
        f"{sum(p.numel() for p in policy.parameters()) / 1e3:.0f} k parameters, router {policy.config.router}"
    )
    recording = out / f"rollout_{args.task}_{args.variation}_{args.seed:05d}.mcap"
    recording.unlink(missing_ok=True)  # a rerun into the same --out replaces its recording
    result = run_rollout(
        policy,
        args.task,
        variation=args.variation,
        seed=args.seed,
        max_seconds=args.max_seconds,
        record_to=str(recording),
    )
    outcome = "success" if result.success else f"no success ({result.failure or 'time up'})"
    print(
        f"{result.task} / {result.variation} seed {result.seed}: {outcome} after {result.duration:.2f} s simulated, "
        f"{result.inference_ms:.1f} ms per policy call"
    )
    print("  stages: " + ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in result.stages.items()))
    print("  metrics: " + ", ".join(f"{k}={v:.3g}" for k, v in result.metrics.items()))
    print(f"recording: {recording}")


if __name__ == "__main__":
    main()
