"""`hmc experiment run|status|report FILE` (plugged into `hmc_app.cli`)."""

from __future__ import annotations

import argparse

from hmc_app.cli_options import add_backend_options, backend_of

__all__ = ["register"]

_KINDS = ("demos", "dataset", "train", "eval")


def register(subparsers, bench_subparsers) -> None:
    ep = subparsers.add_parser(
        "experiment",
        help="an experiment file from data to tables: run, status, report",
        description="An experiment file (TOML, see experiments/*.toml) names the demonstrations, the shared "
        "training recipe, the variants and the evaluation. `run` makes every step not made yet (content-keyed, "
        "so an interrupted run resumes and a changed setting or module remakes only what it decides); "
        "`status` lists the steps; `report` writes the tables and the plot.",
    )
    sub = ep.add_subparsers(dest="experiment_command", metavar="ACTION")
    sub.required = True
    rp = sub.add_parser("run", help="make every step not made yet", description="Make every step not made yet.")
    rp.add_argument("file", metavar="FILE", help="experiment file (TOML)")
    rp.add_argument("--workers", type=int, default=1, help="processes for demos and evaluation (default %(default)s)")
    add_backend_options(rp)
    rp.add_argument(
        "--parallel",
        type=int,
        default=None,
        metavar="N",
        help="trainings run at once (default: --workers), each on the recipe's threads",
    )
    rp.add_argument(
        "--launcher",
        default=None,
        metavar="CMD",
        help="what starts each training before `-m hmc_app.cli train ...` (default: this Python; e.g. "
        "'torchrun --nproc_per_node 4' for DistributedDataParallel)",
    )
    rp.add_argument(
        "--only", default=None, metavar="KINDS", help=f"comma-separated step kinds to make ({', '.join(_KINDS)})"
    )
    rp.set_defaults(func=_run)
    sp = sub.add_parser("status", help="list the steps and which are made", description="List the steps.")
    sp.add_argument("file", metavar="FILE", help="experiment file (TOML)")
    sp.set_defaults(func=_status)
    tp = sub.add_parser(
        "report",
        help="write the tables and the plot from the trials so far",
        description="Write report.md, the CSV tables, sweep.png and trials.csv into the report folder.",
    )
    tp.add_argument("file", metavar="FILE", help="experiment file (TOML)")
    tp.add_argument(
        "--docs", default=None, metavar="MD", help="also replace the experiment's section of this Markdown file"
    )
    tp.set_defaults(func=_report)


def _run(args: argparse.Namespace) -> int:
    from hmc_app.cli_options import split_names
    from hmc_app.errors import ConfigError
    from hmc_app.experiment import load_experiment, run_experiment

    config = load_experiment(args.file)
    kinds = split_names(args.only) if args.only else list(_KINDS)
    for k in kinds:
        if k not in _KINDS:
            raise ConfigError(f"--only: unknown step kind {k!r}; valid: {', '.join(_KINDS)}")
    if args.parallel is not None and args.parallel < 1:
        raise ConfigError("--parallel must be at least 1")
    run_experiment(
        config,
        backend=backend_of(args),
        launcher=args.launcher,
        parallel=args.parallel,
        only=lambda s: s.kind in kinds,
        log=lambda line: print(line, flush=True),
    )
    return 0


def _status(args: argparse.Namespace) -> int:
    from hmc_app.experiment import load_experiment, plan_steps
    from hmc_app.experiment.runner import step_progress

    config = load_experiment(args.file)
    steps = plan_steps(config)
    for s in steps:
        state = "made" if s.done else ("started" if s.folder.is_dir() else "to make")
        more = f"  ({step_progress(s)})" if state == "started" else ""
        print(f"{state:<8} {s.name:<48} {s.folder}{more}")
    print(f"{sum(s.done for s in steps)} of {len(steps)} steps made")
    return 0


def _report(args: argparse.Namespace) -> int:
    from hmc_app.experiment import load_experiment, report_experiment

    path = report_experiment(load_experiment(args.file), docs=args.docs)
    print(path.read_text())
    print(f"report in {path.parent}/")
    return 0
