"""The `hmc` command: one entry point with a subcommand per job.

    hmc teleop         the teleoperation page (viser) with the simulation in real time
    hmc replay         recorded episodes played back in the browser
    hmc demos          scripted-expert demonstrations in bulk (`hmc_app.demos.cli`)
    hmc data           datasets from recordings, LeRobot export (`hmc_app.dataset.cli`)
    hmc record check   what a recording holds (`hmc_app.record.cli`)
    hmc train, rollout, eval   policies (`hmc_app.policy.cli`)
    hmc experiment     an experiment file from data to tables (`hmc_app.experiment.cli`)
    hmc bench          benchmarks: sim, control, teleop, record, policy
    hmc info           the robot model and the task scenes

Subcommand modules register themselves (`_PLUGINS`) and import their heavy modules inside
their handlers, so `hmc --help` loads neither MuJoCo nor torch. A user's mistake (an
`HmcError`) is one line `hmc: error: ...` and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
import time

from hmc_app.bench import TICKS
from hmc_app.bench.estimator_bench import SOLVES, bench_estimator
from hmc_app.bench.pipeline_bench import bench_pipeline
from hmc_app.bench.teleop_bench import bench_teleop
from hmc_app.cli_options import default_of, split_names
from hmc_app.errors import ConfigError, HmcError
from hmc_app.headless import use_egl_without_display
from hmc_app.teleop.address import DEFAULT_HOST, DEFAULT_PORT, is_loopback
from hmc_app.teleop.heartbeat import STALE_AFTER
from hmc_app.teleop.loop_priority import LOOP_PRIORITY
from hmc_app.vocabulary import TASK_NAMES, VARIATIONS

use_egl_without_display()

__all__ = ["main", "build_parser", "add_scene_args"]

#: Modules that add subcommands (see build_parser).
_PLUGINS = (
    "hmc_app.record.cli",
    "hmc_app.demos.cli",
    "hmc_app.dataset.cli",
    "hmc_app.policy.cli",
    "hmc_app.experiment.cli",
)


def add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", default="wipe_table", help=f"task scene: {', '.join(TASK_NAMES)} (default %(default)s)")
    p.add_argument(
        "--variation", default="seen", help=f"variation set: {' or '.join(VARIATIONS)} (default %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the task randomizer (default %(default)s)")
    p.add_argument(
        "--robot-xml",
        default=None,
        metavar="PATH",
        help="a G1 29-DoF MJCF to use instead of the built-in description (same joint names)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hmc", description="HMC teleoperation, control and learning for a simulated Unitree G1."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    tp = sub.add_parser(
        "teleop",
        help="teleoperate the G1 in a task scene from the browser (http://HOST:PORT)",
        description="Serve the teleoperation page (viser) at http://HOST:PORT: the simulated G1 in a task "
        "scene in real time, hand and head gizmos (mink IK), contact-force arrows, and the "
        "second operator's dashboard (modes and blend, gains, force, whole body, e-stop, "
        "scene, recording, live plots). Prints the task status once a simulated second.",
    )
    add_scene_args(tp)
    tp.add_argument("--host", default=DEFAULT_HOST, help="address to serve on (default %(default)s, this machine only)")
    tp.add_argument("--port", type=int, default=DEFAULT_PORT, help="port to serve on (default %(default)s)")
    tp.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many simulated seconds (default: run until Ctrl-C)",
    )
    tp.add_argument(
        "--stale-after",
        type=float,
        default=STALE_AFTER,
        metavar="S",
        help="seconds without an answer from the controlling tab before its commands stop and the arms "
        f"damp (default {STALE_AFTER:g}; raise it for a page that renders slowly, e.g. software WebGL)",
    )
    _add_loop_priority(tp)

    bp = sub.add_parser(
        "bench",
        help="benchmarks",
        description="Measure speed. `hmc bench sim`: per task scene, mj_step time, "
        "one 500 Hz control tick with a PD hold through RobotInterface, and the real-time factor, on one core.",
    )
    bsub = bp.add_subparsers(dest="bench", metavar="WHAT")
    bsub.required = True
    bs = bsub.add_parser(
        "sim", help="simulation cost per task scene", description="Simulation cost per task scene, on one core."
    )
    bs.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated task names (default: all)")
    bs.add_argument("--ticks", type=int, default=TICKS, help="control ticks per timing block (default %(default)s)")
    bs.add_argument("--robot-xml", default=None, metavar="PATH", help="benchmark a user G1 MJCF instead")

    bc = bsub.add_parser(
        "control",
        help="HMC-Controller tick cost beside mj_step",
        description="Cost of one full meta-controller tick (robot model, force estimator, all four "
        "experts, blend, filter, safety) beside mj_step of the same scene, as a ratio.",
    )
    bc.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated task names (default: all)")
    bc.add_argument("--ticks", type=int, default=TICKS, help="ticks per timing block (default %(default)s)")

    bt = bsub.add_parser(
        "teleop",
        help="teleop page: IK cost, scene rate, gizmo latency",
        description="IK solve time per 50 Hz tick, the scene update rate while the simulation runs "
        "in real time with the page serving, and the latency from a gizmo update to the "
        "command and to the robot state reflecting it, and the loop's tick time and late ticks.",
    )
    bt.add_argument("--task", default=default_of(bench_teleop, "task"), help="task scene (default %(default)s)")
    bt.add_argument(
        "--tab",
        action="store_true",
        help="also time the loop with a headless Chromium tab showing the page (needs .[test])",
    )
    _add_loop_priority(bt)

    bf = bsub.add_parser(
        "faults",
        help="the fault campaign: faults injected for real, outcomes measured",
        description="Inject each fault of the campaign (NaN, inf and huge values in every field of an operator "
        "command, commands that stop, broken checkpoints and datasets, recorder faults, a port in use, a "
        "misbehaving page client, a stalled operator thread, a browser tab killed mid-drag) REPEATS times into "
        "the real parts and print what happened and whether the app's promise held (see docs/reliability.md). "
        "The page and browser areas serve the page; browser needs Chromium and playwright (.[test]).",
    )
    bf.add_argument("--repeats", type=int, default=1, help="injections of each fault (default %(default)s)")
    bf.add_argument("--areas", default="control,files,server", help="comma-separated areas (default %(default)s)")

    bk = bsub.add_parser(
        "soak",
        help="the page served for a long time, a headless Chromium tab driving it",
        description="Serve the page with a Chromium tab (Playwright) dragging gizmos, changing modes, "
        "collecting episodes and reconnecting, and sample resident memory, the loop's rate, its tick compute "
        "time and late ticks; exit status 1 when a promise (memory growth, tick budget, no errors) fails.",
    )
    bk.add_argument("--minutes", type=float, default=60.0, help="how long (default %(default)s)")
    bk.add_argument("--task", default="lift_bottle", help="task scene (default %(default)s)")

    be = bsub.add_parser(
        "estimator",
        help="palm-force estimate against the true contact force, in task contact",
        description="Scripted episodes of each task, kind and variation: on the ticks where a hand's true contact "
        "force is above 3 N, the median and 90th-percentile relative error of the estimated force vector, the "
        "error along the contact normal, the conditioning of the palm Jacobian, and where the hybrid expert "
        "presses, the true normal force against its set-point; then the bias at rest in each scene.",
    )
    be.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated task names (default: all)")
    be.add_argument(
        "--kinds",
        default=",".join(default_of(bench_estimator, "kinds")),
        help="comma-separated expert kinds (default %(default)s)",
    )
    be.add_argument(
        "--variation", default=",".join(VARIATIONS), help="comma-separated variation sets (default %(default)s)"
    )
    be.add_argument(
        "--seeds",
        type=int,
        default=default_of(bench_estimator, "seeds"),
        help="episodes per task, kind and variation: seeds 0 .. N-1 (default %(default)s)",
    )
    be.add_argument("--max-seconds", type=float, default=None, help="cap each episode's simulated time")
    be.add_argument(
        "--solve",
        default=default_of(bench_estimator, "solve"),
        choices=SOLVES,
        help="the controller's palm-wrench solve in these episodes: joint (both palms from all 17 torques, the "
        "waist's included, with a force prior) or arm (each palm from its arm's 7); default %(default)s",
    )
    be.add_argument(
        "--observer-gain",
        type=float,
        default=None,
        help="the momentum observer's gain K_o [1/s] in these episodes (default: the controller's)",
    )
    be.add_argument("--workers", type=int, default=1, help="episodes run at once, one process each (default 1)")

    bpl = bsub.add_parser(
        "pipeline",
        help="where a scripted episode's time goes, per tick, against mj_step",
        description="One recorded scripted episode per task (seed 0, seen): each part of the loop (controller, "
        "whole body, task, ground truth, robot read, head camera, recorder, operator) per control tick and as a "
        "ratio to mj_step in the same run; the episode's real-time factor without and with the head camera at "
        "25 Hz; the recording's size and read time per robot-second. An untimed run of the same episode comes "
        "first, so compiled kernels are ready before anything is timed.",
    )
    bpl.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated task names (default: all)")
    bpl.add_argument("--kind", default=default_of(bench_pipeline, "kind"), help="expert kind (default %(default)s)")
    bpl.add_argument("--max-seconds", type=float, default=None, help="cap each episode's simulated time")

    rp = sub.add_parser(
        "replay",
        help="play recorded episodes back in the browser (http://HOST:PORT)",
        description="Serve a page that plays MCAP episodes back: a timeline with play/pause and speed, the robot "
        "and the task objects posed from the recording, estimated and true palm forces, the phase and mode, "
        "plots of weights, forces and stiffness, the head camera, the metadata and result; a list of the "
        "episodes with Keep and Discard (the folder's curation.json, which hmc data build honours).",
    )
    rp.add_argument("paths", nargs="+", metavar="FILE|FOLDER", help="episode files or folders of them")
    rp.add_argument("--host", default=DEFAULT_HOST, help="address to serve on (default %(default)s, this machine only)")
    rp.add_argument("--port", type=int, default=DEFAULT_PORT, help="port to serve on (default %(default)s)")
    rp.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: Ctrl-C)")

    ip = sub.add_parser(
        "info",
        help="describe the robot and the task scenes",
        description="Print the robot model's joints, "
        "masses and motor limits, and each task's variation ranges for a seed.",
    )
    add_scene_args(ip)

    # Subsystems that bring their own subcommands: each module has
    # register(subparsers, bench_subparsers), and sets `func` on its parsers.
    for module in _PLUGINS:
        try:
            plugin = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name is None or not module.startswith(exc.name):
                raise
            continue
        plugin.register(sub, bsub)
    return parser


def _cmd_replay(args: argparse.Namespace) -> int:
    from hmc_app.teleop.replay import ReplayPage, replay_files

    files = replay_files(args.paths)
    if args.duration is not None and not args.duration > 0:
        raise ConfigError(f"--duration must be positive, got {args.duration:g}")
    page = ReplayPage(files, host=args.host, port=args.port)
    print(f"hmc replay: {len(files)} episode(s) at {page.url}  (Ctrl-C stops)", flush=True)
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        page.stop()
    return 0


def _priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"a SCHED_FIFO priority is an integer in 0-99, got {text!r}")
    return value


def _add_loop_priority(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--loop-priority",
        type=_priority,
        default=LOOP_PRIORITY,
        metavar="N",
        help="SCHED_FIFO priority of the simulation loop's thread, 1-99, where the user may have it "
        "(an rtprio limit or CAP_SYS_NICE); 0 runs it at the default policy (default %(default)s)",
    )


def _cmd_teleop(args: argparse.Namespace) -> int:
    from hmc_app.teleop.app import serve

    if not is_loopback(args.host):
        print(
            f"hmc: warning: serving on {args.host}: anyone who can reach port {args.port} can drive the robot",
            file=sys.stderr,
        )
    if not (args.stale_after > 0 and args.stale_after <= 60):
        raise ConfigError(f"--stale-after must lie in (0, 60] seconds, got {args.stale_after:g}")
    return serve(
        args.task,
        variation=args.variation,
        seed=args.seed,
        robot_xml=args.robot_xml,
        host=args.host,
        port=args.port,
        duration=args.duration,
        stale_after=args.stale_after,
        loop_priority=args.loop_priority,
    )


def _cmd_bench(args: argparse.Namespace) -> int:
    from hmc_app.sim.tasks import task_class

    if args.bench == "estimator":
        return _bench_estimator(args)
    if args.bench == "faults":
        from hmc_app.bench.fault_campaign import AREAS, format_campaign, run_campaign

        areas = tuple(split_names(args.areas))
        if args.repeats < 1 or not areas or any(a not in AREAS for a in areas):
            raise ConfigError(f"--repeats must be at least 1 and --areas some of {', '.join(AREAS)}")
        with contextlib.redirect_stdout(sys.stderr):  # the page's server banners: not the table
            results = run_campaign(repeats=args.repeats, areas=areas)
        print(format_campaign(results))
        return 0 if all(r.ok for r in results) else 1
    if args.bench == "soak":
        from hmc_app.bench.soak import format_soak, run_soak

        task_class(args.task)
        if not args.minutes > 0:
            raise ConfigError("--minutes must be positive")
        with contextlib.redirect_stdout(sys.stderr):
            report = run_soak(seconds=60.0 * args.minutes, task=args.task)
        print(format_soak(report))
        return 0 if report.ok else 1
    if args.bench == "pipeline":
        return _bench_pipeline(args)
    if args.bench == "teleop":
        from hmc_app.bench.teleop_bench import format_teleop_bench

        task_class(args.task)
        with contextlib.redirect_stdout(sys.stderr):
            result = bench_teleop(task=args.task, tab=args.tab, loop_priority=args.loop_priority)
        print(format_teleop_bench(result))
        return 0
    tasks = split_names(args.tasks)
    for t in tasks:
        task_class(t)  # unknown names fail here, before any timing
    if args.ticks < 1:
        raise ConfigError("--ticks must be at least 1")
    if args.bench == "sim":
        from hmc_app.bench.sim_bench import bench_sim, format_sim_bench

        print(format_sim_bench(bench_sim(tasks, ticks=args.ticks, robot_xml=args.robot_xml)))
    elif args.bench == "control":
        from hmc_app.bench.control_bench import bench_control, format_control_bench

        print(format_control_bench(bench_control(tasks, ticks=args.ticks)))
    return 0


def _bench_estimator(args: argparse.Namespace) -> int:
    from hmc_app.bench.estimator_bench import format_estimator_bench, rest_bias
    from hmc_app.demos.demos import check_episode_names

    tasks = split_names(args.tasks)
    kinds = split_names(args.kinds)
    variations = split_names(args.variation)
    for t in tasks:
        for k in kinds:
            for v in variations:
                check_episode_names(t, k, v)  # unknown names fail here, before any episode
    if args.seeds < 1:
        raise ConfigError("--seeds must be at least 1")
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise ConfigError(f"--max-seconds must be positive, got {args.max_seconds}")
    gain = args.observer_gain
    rows = bench_estimator(
        tasks,
        kinds=kinds,
        variations=variations,
        seeds=args.seeds,
        max_time=args.max_seconds,
        solve=args.solve,
        observer_gain=gain,
        workers=args.workers,
    )
    rest = rest_bias(tasks, solve=args.solve, observer_gain=gain)
    print(format_estimator_bench(rows, rest, args.solve, gain))
    return 0


def _bench_pipeline(args: argparse.Namespace) -> int:
    from hmc_app.bench.pipeline_bench import format_pipeline_bench
    from hmc_app.demos.demos import check_episode_names

    tasks = split_names(args.tasks)
    for t in tasks:
        check_episode_names(t, args.kind, "seen")  # unknown names fail here, before any episode
    if args.max_seconds is not None and not args.max_seconds > 0:
        raise ConfigError(f"--max-seconds must be positive, got {args.max_seconds}")
    print(format_pipeline_bench(bench_pipeline(tasks, kind=args.kind, max_time=args.max_seconds)))
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from hmc_app.robot.g1_constants import ALL_JOINTS, JOINT_MOTOR
    from hmc_app.sim.simulation import Simulation

    sim = Simulation(args.task, variation=args.variation, seed=args.seed, robot_xml=args.robot_xml)
    m = sim.model
    robot_mass = sum(m.body_mass[b] for b in range(m.nbody) if m.body_rootid[b] == m.body("pelvis").id)
    print(f"robot: {m.njnt - 1} joints in the scene model, robot mass {robot_mass:.3f} kg, timestep {m.opt.timestep} s")
    for j in ALL_JOINTS:
        lo, hi = m.joint(j).range
        print(
            f"  {j:28s} range [{lo:+.3f}, {hi:+.3f}] rad  torque limit {JOINT_MOTOR[j].torque_limit:5.1f} N m  "
            f"armature {m.dof_armature[m.joint(j).dofadr[0]]:.6f}"
        )
    print(f"task {sim.task.name} ({args.variation}, seed {args.seed}): time limit {sim.task.time_limit} s")
    print(f"  parameters: {sim.task.params}")
    return 0


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run one command. SIGTERM (`kill`, a service manager's stop) ends it as Ctrl-C does, so
    its clean-up runs: a page stops its server and closes its recording, shared memory is
    freed. An interrupted command exits with status 130 and one line, without a traceback;
    one whose output's reader went away (`| head`) exits with status 141, silently."""
    args = build_parser().parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main_thread else None
    try:
        if getattr(args, "func", None) is not None:
            return int(args.func(args) or 0)
        commands = {"teleop": _cmd_teleop, "replay": _cmd_replay, "bench": _cmd_bench, "info": _cmd_info}
        return commands[args.command](args)
    except HmcError as exc:
        print(f"hmc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hmc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of the output went away (`hmc ... | head`): stop quietly, as other
        # command-line tools do, with the rest of the output (and the flush at exit) discarded.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141  # 128 + SIGPIPE
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
