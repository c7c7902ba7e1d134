"""`hmc record check PATH...` and `hmc bench record` (plugged into `hmc_app.cli`)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hmc_app.record.check import CheckReport

__all__ = ["register", "format_check"]


def register(subparsers, bench_subparsers) -> None:
    rp = subparsers.add_parser(
        "record",
        help="inspect episode recordings (MCAP)",
        description="Episode recordings: one MCAP file per episode (see hmc_app.record.schema).",
    )
    rsub = rp.add_subparsers(dest="record_command", metavar="WHAT")
    rsub.required = True
    cp = rsub.add_parser(
        "check",
        help="report what recordings hold and whether they were closed cleanly",
        description="For each episode file (a folder: each of its .mcap files): channels, message counts and rates, duration, whether the file "
        "was closed cleanly and, if not, what its complete chunks recovered. Exit status: "
        "0 all closed cleanly, 1 some had to be recovered, 2 some could not be read.",
    )
    cp.add_argument(
        "files",
        nargs="+",
        metavar="PATH",
        help="episode files (.mcap), or folders of them (each folder's *.mcap files)",
    )
    cp.set_defaults(func=_cmd_check)

    bp = bench_subparsers.add_parser(
        "record",
        help="cost of recording to the 500 Hz loop",
        description="What an EpisodeRecorder costs a ControlSession's loop: flat out, control "
        "ticks per second without and with it in interleaved pairs of short blocks "
        "(overhead in % of the rate); in real time, paced at 500 Hz, the extra work "
        "per tick in % of the 2 ms period and the ticks that overran it.",
    )
    from hmc_app.bench.record_bench import bench_record
    from hmc_app.cli_options import default_of

    def d(name: str):
        return default_of(bench_record, name)

    bp.add_argument("--task", default=d("task"), help="task scene (default %(default)s)")
    bp.add_argument(
        "--seconds", type=float, default=d("seconds"), help="robot time per flat-out block [s] (default %(default)s)"
    )
    bp.add_argument("--repeats", type=int, default=d("repeats"), help="flat-out pairs of blocks (default %(default)s)")
    bp.add_argument(
        "--realtime-seconds",
        type=float,
        default=d("realtime_seconds"),
        help="robot time paced at 500 Hz, each way (default %(default)s; 0 skips the real-time part)",
    )
    bp.add_argument(
        "--camera-every",
        type=int,
        default=d("camera_every"),
        help="ticks between head-camera images, 0 for none (default %(default)s: 20 Hz)",
    )
    bp.add_argument(
        "--command-every",
        type=int,
        default=d("command_every"),
        help="ticks between streamed operator commands (default %(default)s: 50 Hz)",
    )
    bp.set_defaults(func=_cmd_bench)


def _cmd_check(args: argparse.Namespace) -> int:
    from hmc_app.record.check import check_recording
    from hmc_app.record.episode_meta import RecordingError
    from hmc_app.record.episode_reader import episode_files

    outcomes: list[str] = []  # per recording: "closed cleanly", "recovered" or "unreadable"

    def unreadable(exc: RecordingError) -> None:
        print(f"hmc: error: {exc}", file=sys.stderr, flush=True)
        outcomes.append("unreadable")

    for name in args.files:
        try:
            files = [p for p, _ in episode_files([name])]
        except RecordingError as exc:
            unreadable(exc)
            continue
        for path in files:
            try:
                report = check_recording(path)
            except RecordingError as exc:
                unreadable(exc)
                continue
            if len(outcomes) > outcomes.count("unreadable"):
                print()  # between reports
            print(format_check(report), flush=True)
            outcomes.append("closed cleanly" if report.closed_cleanly else "recovered")
    if len(outcomes) > 1:
        kinds = ("closed cleanly", "recovered", "unreadable")
        print(f"\n{len(outcomes)} recordings: " + ", ".join(f"{outcomes.count(k)} {k}" for k in kinds), flush=True)
    return 2 if "unreadable" in outcomes else 1 if "recovered" in outcomes else 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from hmc_app.bench.record_bench import bench_record, format_record_bench
    from hmc_app.sim.tasks import task_class

    task_class(args.task)  # an unknown name fails before any timing
    print(
        format_record_bench(
            bench_record(
                args.task,
                seconds=args.seconds,
                repeats=args.repeats,
                camera_every=args.camera_every,
                command_every=args.command_every,
                realtime_seconds=args.realtime_seconds,
            )
        )
    )
    return 0


def format_check(r: CheckReport) -> str:
    """The human-readable report of one file."""
    m = r.meta
    lines = [f"{r.path}: {'closed cleanly' if r.closed_cleanly else 'NOT closed cleanly (recording was interrupted)'}"]
    lines.append(
        f"  episode: task {m.get('task') or '?'} ({m.get('variation') or '?'}, seed {m.get('seed', '?')}), "
        f"source {m.get('source', '?')}, software {m.get('software_version', '?')}, schema version "
        f"{m.get('schema_version')}, robot sha256 {m.get('robot_sha256', '')[:12] or '?'}"
    )
    if r.result is not None:
        stages = json.loads(r.result.get("stages", "{}") or "{}")
        st = " ".join(f"{k}={'yes' if v else 'no'}" for k, v in stages.items()) or "-"
        lines.append(f"  result: success {r.result.get('success')}, stages {st}")
    else:
        lines.append("  result: none (no hmc.result record)")
    lines.append(f"  duration {r.duration:.3f} s, {r.messages} messages in {r.chunks} chunks, {r.size / 1e6:.2f} MB")
    if not r.closed_cleanly:
        lost = f"; {r.bad_chunks} corrupt chunk(s) skipped" if r.bad_chunks else ""
        lines.append(
            f"  recovered: {r.chunks} complete chunks ({r.duration:.3f} s of robot time, {r.messages} messages)"
            f"; lost: what was not yet in a finished chunk ({r.problem or 'no footer'}){lost}"
        )
    width = max([len(c.topic) for c in r.channels] + [7])
    lines.append(f"  {'channel':{width}s}  {'schema':26s} {'messages':>8s}  {'rate':>9s}")
    for c in r.channels:
        span = c.last - c.first
        rate = f"{(c.messages - 1) / span:7.1f} Hz" if c.messages > 1 and span > 0 else "        -"
        lines.append(f"  {c.topic:{width}s}  {c.schema:26s} {c.messages:8d}  {rate}")
    return "\n".join(lines)
