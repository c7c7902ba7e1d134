"""`hmc demos`: scripted demonstrations in bulk (plug-in of `hmc_app.cli`)."""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING

from hmc_app.errors import ConfigError

if TYPE_CHECKING:
    from hmc_app.demos.demos import EpisodeResult

__all__ = ["register", "cmd_demos", "cmd_tables", "format_rates"]

_PUSH_HELP = {
    "force": "peak force of random pushes on the hands [N] during each episode, DART-style data: the expert's labels "
    "stay its own while the pushed robot visits states off its trajectory (default %(default)s: none)",
    "rate": "mean pushes per second (default %(default)s)",
    "duration": "length of one half-sine push [s] (default %(default)s)",
    "hands": "which hands are pushed: left, right, both (default %(default)s)",
}


def register(subparsers, bench_subparsers) -> None:
    from hmc_app.cli_options import add_backend_options, add_dataclass_options
    from hmc_app.demos.hand_pushes import PushConfig
    from hmc_app.robot.g1_constants import COMPLIANT_CARTESIAN_STIFFNESS
    from hmc_app.vocabulary import EXPERT_KINDS, TASK_NAMES, VARIATIONS

    p = subparsers.add_parser(
        "demos",
        help="scripted demonstrations in bulk (position-only, multi-expert or compliant-only)",
        description="Run scripted-expert episodes of a task in parallel processes through the same control "
        "session as teleoperation, record each to --out as MCAP (when the recorder is installed), "
        "and print success rates and per-stage rates. Episode i uses seed --seed + i.",
    )
    p.add_argument("--task", required=True, help=f"task: {', '.join(TASK_NAMES)}")
    p.add_argument(
        "--experts",
        required=True,
        help=f"expert kind: {', '.join(EXPERT_KINDS)} (position: the position "
        "expert throughout; multi: experts switched by phase; compliant: the Cartesian-impedance expert "
        f"throughout at one fixed {COMPLIANT_CARTESIAN_STIFFNESS:.0f} N/m stiffness, contact made by "
        "commanding the palm into the surface)",
    )
    p.add_argument(
        "--variation", default="seen", help=f"variation set: {' or '.join(VARIATIONS)} (default %(default)s)"
    )
    p.add_argument("--episodes", type=int, required=True, help="number of episodes")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the recordings")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (default %(default)s)")
    p.add_argument(
        "--camera-every",
        type=int,
        default=50,
        metavar="TICKS",
        help="control ticks between recorded head-camera images (default %(default)s: 10 Hz; 0: none)",
    )
    p.add_argument(
        "--camera-process",
        choices=("auto", "yes", "no"),
        default="auto",
        help="render the head camera in a process of its own beside each worker, the loop running on (the "
        "recordings are the same); auto: yes where the machine has more cores than local workers "
        "(default %(default)s)",
    )
    add_dataclass_options(
        p,
        PushConfig,
        _PUSH_HELP,
        prefix="push_",
        exclude=("start",),
        metavars={"force": "N", "rate": "HZ", "duration": "S"},
    )
    add_backend_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demos)

    for name, what, default_out in (
        (
            "matrix",
            "the phase-by-expert matrix: each phase of each task's multi-expert script run by each of the four "
            "experts, the other phases as the script's phase table says",
            "experiments/scripted",
        ),
        (
            "premise",
            "the premise table: position-only, multi-expert and compliant-only scripts per task",
            "experiments/scripted",
        ),
    ):
        t = subparsers.add_parser(
            name,
            help=what.split(":")[0],
            description=f"Measure {what}, over seeded episodes per cell and variation; write {name}.md and "
            f"{name}.csv to --out. Episodes are kept in --out/episodes.jsonl keyed by the code's hash: a rerun "
            "runs only what is missing for the current code.",
        )
        t.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated tasks (default: all)")
        t.add_argument("--variations", default=",".join(VARIATIONS), help="comma-separated (default %(default)s)")
        t.add_argument("--episodes", type=int, default=15, help="episodes per cell and variation (default %(default)s)")
        t.add_argument("--seed", type=int, default=1000, help="seed of the first episode (default %(default)s)")
        t.add_argument("--out", default=default_out, metavar="DIR", help="output folder (default %(default)s)")
        t.add_argument("--workers", type=int, default=1, help="worker processes (default %(default)s)")
        add_backend_options(t)
        if name == "matrix":
            t.add_argument("--phases", default=None, help="comma-separated phases to swap (default: every phase)")
        t.add_argument("--no-progress", action="store_true", help="no progress bar")
        t.set_defaults(func=cmd_tables, table=name)


def cmd_demos(args: argparse.Namespace) -> int:
    from hmc_app.cli_options import backend_of, parse_dataclass
    from hmc_app.demos.demos import camera_process_wanted, check_episode_names, recorder_available, run_demos
    from hmc_app.demos.hand_pushes import PushConfig

    check_episode_names(args.task, args.experts, args.variation)
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}")
    backend = backend_of(args)
    if args.camera_every < 0:
        raise ConfigError(f"--camera-every must be >= 0, got {args.camera_every}")
    if args.seed < 0:
        raise ConfigError(f"--seed must be non-negative, got {args.seed}")
    push = parse_dataclass(PushConfig, args, prefix="push_", exclude=("start",))
    if not recorder_available():
        print(
            "hmc demos: the MCAP recorder (hmc_app.record) is not installed; running without recording", file=sys.stderr
        )
    t0 = time.perf_counter()
    results = run_demos(
        args.task,
        args.experts,
        args.variation,
        args.episodes,
        out=args.out,
        seed=args.seed,
        progress=not args.no_progress,
        camera_every=args.camera_every,
        push=push,
        backend=backend,
        camera_process=camera_process_wanted(args.camera_process, backend),
    )
    print(format_rates(results))
    where = f"{args.workers} worker(s)" if backend.name == "local" else f"Ray ({backend.address or 'local instance'})"
    print(f"  wall time {time.perf_counter() - t0:.1f} s on {where}")
    return 0


def cmd_tables(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hmc_app.cli_options import backend_of
    from hmc_app.demos import phase_matrix as pm
    from hmc_app.vocabulary import VARIATIONS

    tasks = pm.known_tasks(x for x in args.tasks.split(",") if x)
    variations = [x for x in args.variations.split(",") if x]
    for v in variations:
        if v not in VARIATIONS:
            raise ConfigError(f"unknown variation {v!r}; valid: {', '.join(VARIATIONS)}")
    if not tasks or not variations:
        raise ConfigError("--tasks and --variations must name at least one each")
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {args.episodes}")
    backend = backend_of(args)
    phases = None
    if args.table == "matrix" and args.phases is not None:
        phases = [x for x in args.phases.split(",") if x]
    if args.table == "matrix":
        cells = pm.matrix_cells(tasks, variations, phases)
    else:
        cells = pm.premise_cells(tasks, variations)
    t0 = time.perf_counter()
    bar = tqdm(desc=args.table, unit="ep", disable=args.no_progress, file=sys.stderr)
    try:
        rows = pm.run_cells(
            cells, args.episodes, args.out, seed=args.seed, backend=backend, on_result=lambda _row: bar.update(1)
        )
    finally:
        bar.close()
    if args.table == "matrix":
        tables = pm.matrix_tables(rows, tasks, variations, phases)
    else:
        tables = pm.premise_tables(rows, tasks, variations)
    md_path, csv_path = pm.write_tables(args.out, args.table, *tables)
    print(md_path.read_text())
    print(
        f"wrote {md_path} and {csv_path} ({len(cells)} cells x {args.episodes} episodes) in {time.perf_counter() - t0:.0f} s"
    )
    return 0


def format_rates(results: list[EpisodeResult]) -> str:
    """Success rate, per-stage rates and failure reasons of a batch, as text."""
    if not results:
        return "no episodes"
    r0 = results[0]
    n = len(results)
    ok = sum(r.success for r in results)
    lines = [f"{r0.task} {r0.kind} {r0.variation}: success {ok}/{n} = {100.0 * ok / n:.0f} %"]
    stages: dict[str, int] = {}
    for r in results:
        for k, v in r.stages.items():
            stages[k] = stages.get(k, 0) + int(bool(v))
    if stages:
        lines.append("  stages: " + ", ".join(f"{k} {100.0 * v / n:.0f} %" for k, v in stages.items()))
    reasons: dict[str, int] = {}
    for r in results:
        if not r.success:
            key = (r.failure or "?").split(":")[0]
            reasons[key] = reasons.get(key, 0) + 1
    if reasons:
        lines.append("  failures: " + ", ".join(f"{k} x{v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])))
    n_push = sum(r.pushes for r in results)
    if n_push:
        lines.append(f"  pushes: {n_push} on the hands, {n_push / n:.1f} per episode")
    wall = sum(r.wall for r in results)
    lines.append(f"  {wall:.0f} s of worker time, {sum(r.duration for r in results):.0f} s simulated")
    return "\n".join(lines)
