"""Record a scripted-expert episode as MCAP

One episode of a task scene, driven by the task's scripted expert through a
`ControlSession` (the same 500 Hz loop the teleop page runs), is written as one MCAP file:
robot state, motor commands, blend weights, palm wrench estimates, the simulator's true
palm forces, operator commands and, with `--camera-every`, head-camera images. The
example prints how the episode ended and what the file holds, per channel (as
`hmc record check` does).
Foxglove can open the file too.

Expert kinds: "multi" switches and blends experts per phase (for lift_bottle, a
Cartesian-impedance squeeze); "position" and "compliant" use one expert throughout.

Run:
    .venv/bin/python examples/02_scripted_episode_recorded.py [--task lift_bottle] [--kind multi]
        [--seed 0] [--max-seconds 3] [--camera-every 50 (0: no images)] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from hmc_app.headless import use_egl_without_display

use_egl_without_display()

from hmc_app.demos import run_episode
from hmc_app.record import check_recording
from hmc_app.vocabulary import EXPERT_KINDS, TASK_NAMES, VARIATIONS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="lift_bottle", choices=TASK_NAMES)
    parser.add_argument("--kind", default="multi", choices=EXPERT_KINDS)
    parser.add_argument("--variation", default="seen", choices=VARIATIONS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="cut the episode after this much simulated time [s] (default: until it ends)",
    )
    parser.add_argument(
        "--camera-every",
        type=int,
        default=50,
        help="control ticks between recorded head-camera images (0: none; 50: 10 Hz)",
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for the recording (default: a new temp dir)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hmc_example_02_"))

    result = run_episode(
        args.task,
        args.kind,
        args.variation,
        args.seed,
        out=out,
        max_time=args.max_seconds,
        camera_every=args.camera_every,
    )
    outcome = "success" if result.success else f"no success ({result.failure})"
    print(
        f"{result.task} / {result.kind} / {result.variation} seed {result.seed}: {outcome} after "
        f"{result.duration:.2f} s simulated ({result.wall:.1f} s wall)"
    )
    print("  phases: " + " -> ".join(result.phases))
    print("  stages: " + ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in result.stages.items()))
    print("  metrics: " + ", ".join(f"{k}={v:.3g}" for k, v in result.metrics.items()))
    if result.path is None:
        raise SystemExit("the MCAP recorder is not installed: nothing was recorded")
    report = check_recording(result.path)
    print(
        f"recording: {report.path} ({report.size / 1e6:.2f} MB, "
        f"{'closed cleanly' if report.closed_cleanly else 'NOT closed cleanly'}, {report.duration:.2f} s, "
        f"{report.messages} messages)"
    )
    for channel in report.channels:
        print(f"  {channel.topic:32s} {channel.schema:26s} {channel.messages:6d} messages")


if __name__ == "__main__":
    main()
