"""`hmc data build`: episode recordings to a training dataset; `hmc data export-lerobot`: a
dataset (or recordings) as a LeRobot v3.0 dataset (plug-in of `hmc_app.cli`).

Heavy modules (MuJoCo, the recorder's reader) load inside the handler, so `hmc --help`
stays fast."""

from __future__ import annotations

import argparse
import json
import sys
import time

__all__ = ["register", "cmd_data_build", "cmd_data_export_lerobot"]


def register(subparsers, bench_subparsers) -> None:
    p = subparsers.add_parser(
        "data",
        help="datasets for training: `hmc data build RECORDINGS... --out DIR`",
        description="Turn episode recordings (MCAP) into training datasets.",
    )
    sub = p.add_subparsers(dest="data_command", metavar="WHAT")
    sub.required = True
    b = sub.add_parser(
        "build",
        help="build a dataset (memory-mapped .npy arrays + meta.json) from recordings",
        description="Sample each episode at the policy rate from its first operator command on: head image "
        "resized to the policy resolution, proprioception (q, dq, IMU, estimated palm wrenches), the "
        "unified action with its mask (fields of experts that do not apply are zero and masked), the "
        "modality id, the router target (the modality one-hot through a first-order low-pass filter, "
        "time constant --router-tau) and the whole-body command; action chunks are sliced at load time. "
        "Writes DIR atomically (a failed build leaves nothing) with normalization statistics in "
        "DIR/meta.json. See hmc_app/dataset/dataset.py for the format.",
    )
    b.add_argument(
        "recordings",
        nargs="*",
        metavar="RECORDING",
        help="episode files (.mcap) or folders of them (their *.mcap files, not recursive)",
    )
    b.add_argument("--out", required=True, metavar="DIR", help="dataset directory to create")
    _build_options(b, defaults=True)
    b.add_argument("--overwrite", action="store_true", help="replace DIR if it already holds a dataset")
    b.add_argument("--quiet", action="store_true", help="no per-episode lines")
    b.set_defaults(func=cmd_data_build)

    x = sub.add_parser(
        "export-lerobot",
        help="write a LeRobot v3.0 dataset (parquet, PNG images, meta/info.json) from a dataset",
        description="Write a LeRobot v3.0 dataset from INPUT: a dataset built by `hmc data build` (DIR with "
        "meta.json), or recordings (.mcap files or folders), which are first built with the build "
        "options below. One LeRobot frame per dataset sample, same values: observation.state "
        "(proprioception), observation.images.head (PNG inside the parquet, an `image` feature), action "
        "(the command the controller executed: the shared targets, the weights, the whole-body command and the "
        "profile fields of the experts that apply somewhere in the data, names from the action "
        "layout), and hmc.* features: the whole unified action and its mask, the action split per expert group, modality, router target, whole-body command, robot "
        "time. Writes OUT atomically (a failed export leaves nothing). See "
        "hmc_app/dataset/export_lerobot.py for the layout.",
    )
    x.add_argument(
        "inputs", nargs="*", metavar="INPUT", help="a dataset directory, or recordings (.mcap files or folders)"
    )
    x.add_argument("--out", required=True, metavar="DIR", help="LeRobot dataset directory to create")
    _build_options(x, defaults=False)
    x.add_argument("--overwrite", action="store_true", help="replace OUT if it already holds a LeRobot dataset")
    x.add_argument("--quiet", action="store_true", help="no per-episode lines")
    x.set_defaults(func=cmd_data_export_lerobot)


def _build_options(p: argparse.ArgumentParser, *, defaults: bool) -> None:
    """The options of a dataset build; with defaults=False they default to None (unset)."""
    from hmc_app.cli_options import default_of
    from hmc_app.dataset.build import build_dataset

    def d(name: str):
        return default_of(build_dataset, name) if defaults else None

    def shown(name: str) -> str:  # the default, also where the option defaults to "unset"
        return str(default_of(build_dataset, name))

    note = "" if defaults else " (recordings only)"
    p.add_argument(
        "--rate", type=float, default=d("rate"), metavar="HZ", help=f"policy rate [Hz] (default {shown('rate')}){note}"
    )
    p.add_argument(
        "--image-size",
        type=int,
        default=d("image_size"),
        metavar="PX",
        help=f"side of the square policy image [px] (default {shown('image_size')}){note}",
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=d("chunk"),
        metavar="K",
        help=f"action-chunk length the loader gives by default (default {shown('chunk')}){note}",
    )
    p.add_argument(
        "--router-tau",
        type=float,
        default=d("router_tau"),
        metavar="S",
        help=f"time constant of the router target's low-pass filter [s] (default {shown('router_tau')}; "
        f"0: raw one-hot){note}",
    )
    p.add_argument(
        "--position-only",
        action="store_true",
        default=d("position_only"),
        help="mark every episode as position-only pretraining data: non-position experts' fields and "
        f"the blend weights are zeroed and masked out, the router target is not a training target{note}",
    )
    p.add_argument(
        "--recover",
        action="store_true",
        default=d("recover"),
        help=f"use the complete chunks of recordings that were not closed cleanly (default: refuse them){note}",
    )
    p.add_argument(
        "--successful-only",
        action="store_true",
        default=d("successful_only"),
        help=f"skip episodes whose recorded result is not a success (listed as skipped){note}",
    )
    p.add_argument(
        "--interventions-only",
        action="store_true",
        default=d("interventions_only"),
        help="keep only the operator's corrections of a policy (from a takeover to the hand back, by the "
        f"recordings' control events), each one an episode of the dataset{note}",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=d("workers"),
        metavar="K",
        help=f"processes reading the recordings in parallel (default {shown('workers')}; the result does not depend "
        f"on it){note}",
    )


def cmd_data_build(args: argparse.Namespace) -> int:
    from hmc_app.dataset.build import build_dataset
    from hmc_app.dataset.dataset import load_dataset

    t0 = time.perf_counter()
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    out = build_dataset(
        args.recordings,
        args.out,
        rate=args.rate,
        image_size=args.image_size,
        chunk=args.chunk,
        position_only=args.position_only,
        recover=args.recover,
        router_tau=args.router_tau,
        overwrite=args.overwrite,
        successful_only=args.successful_only,
        interventions_only=args.interventions_only,
        workers=args.workers,
        log=log,
    )
    ds = load_dataset(out)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    skipped = len(ds.meta["skipped"])
    kind = " (position-only)" if args.position_only else ""
    print(
        f"wrote {out}{kind}: {len(ds)} samples at {ds.meta['rate_hz']:g} Hz from {len(ds.episodes)} episodes"
        f"{f', {skipped} skipped' if skipped else ''}, {size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s"
    )
    return 0


def cmd_data_export_lerobot(args: argparse.Namespace) -> int:
    from hmc_app.dataset.export_lerobot import export_lerobot
    from hmc_app.errors import DatasetError

    t0 = time.perf_counter()
    if not args.inputs:
        raise DatasetError("no input given: name a dataset directory (from `hmc data build`) or recordings")
    names = {
        "rate": "rate",
        "image_size": "image_size",
        "chunk": "chunk",
        "router_tau": "router_tau",
        "position_only": "position_only",
        "recover": "recover",
        "successful_only": "successful_only",
        "interventions_only": "interventions_only",
        "workers": "workers",
    }
    options = {k: getattr(args, a) for a, k in names.items() if getattr(args, a) not in (None, False)}
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    out = export_lerobot(args.inputs, args.out, overwrite=args.overwrite, build_options=options, log=log)
    info = json.loads((out / "meta" / "info.json").read_text())
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(
        f"wrote {out}: LeRobot {info['codebase_version']}, {info['total_frames']} frames at {info['fps']} fps in "
        f"{info['total_episodes']} episodes ({info['total_tasks']} task(s)), {size / 1e6:.1f} MB, "
        f"{time.perf_counter() - t0:.1f} s"
    )
    return 0
