"""`hmc data build`: episode recordings to a training dataset (plug-in of `hmc_app.cli`).

Heavy modules (MuJoCo, the recorder's reader) load inside the handler, so `hmc --help`
stays fast."""

from __future__ import annotations

import argparse
import sys
import time

__all__ = ["register", "cmd_data_build"]


def register(subparsers, bench_subparsers) -> None:
    p = subparsers.add_parser("data", help="datasets for training: `hmc data build RECORDINGS... --out DIR`",
                              description="Turn episode recordings (MCAP) into training datasets.")
    sub = p.add_subparsers(dest="data_command", metavar="WHAT")
    sub.required = True
    b = sub.add_parser(
        "build", help="build a dataset (memory-mapped .npy arrays + meta.json) from recordings",
        description="Sample each episode at the policy rate from its first operator command on: head image "
                    "resized to the policy resolution, proprioception (q, dq, IMU, estimated palm wrenches), the "
                    "unified action with its mask (fields of experts that do not apply are zero and masked), the "
                    "modality id, the router target (the modality one-hot through a first-order low-pass filter, "
                    "time constant --router-tau) and the whole-body command; action chunks are sliced at load time. "
                    "Writes DIR atomically (a failed build leaves nothing) with normalization statistics in "
                    "DIR/meta.json. See hmc_app/data/dataset.py for the format.")
    b.add_argument("recordings", nargs="*", metavar="RECORDING",
                   help="episode files (.mcap) or folders of them (their *.mcap files, not recursive)")
    b.add_argument("--out", required=True, metavar="DIR", help="dataset directory to create")
    b.add_argument("--rate", type=float, default=25.0, metavar="HZ", help="policy rate [Hz] (default 25)")
    b.add_argument("--image-size", type=int, default=96, metavar="PX",
                   help="side of the square policy image [px] (default 96)")
    b.add_argument("--chunk", type=int, default=16, metavar="K",
                   help="action-chunk length the loader gives by default (default 16)")
    b.add_argument("--router-tau", type=float, default=0.2, metavar="S",
                   help="time constant of the router target's low-pass filter [s] (default 0.2; 0: raw one-hot)")
    b.add_argument("--position-only", action="store_true",
                   help="mark every episode as position-only pretraining data: non-position experts' fields and "
                        "the blend weights are zeroed and masked out, the router target is not a training target")
    b.add_argument("--recover", action="store_true",
                   help="use the complete chunks of recordings that were not closed cleanly (default: refuse them)")
    b.add_argument("--overwrite", action="store_true", help="replace DIR if it already holds a dataset")
    b.add_argument("--quiet", action="store_true", help="no per-episode lines")
    b.set_defaults(func=cmd_data_build)


def cmd_data_build(args: argparse.Namespace) -> int:
    from hmc_app.data.dataset import build_dataset, load_dataset

    t0 = time.perf_counter()
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    out = build_dataset(args.recordings, args.out, rate=args.rate, image_size=args.image_size, chunk=args.chunk,
                        position_only=args.position_only, recover=args.recover, router_tau=args.router_tau,
                        overwrite=args.overwrite, log=log)
    ds = load_dataset(out)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    skipped = len(ds.meta["skipped"])
    kind = " (position-only)" if args.position_only else ""
    print(f"wrote {out}{kind}: {len(ds)} samples at {ds.meta['rate_hz']:g} Hz from {len(ds.episodes)} episodes"
          f"{f', {skipped} skipped' if skipped else ''}, {size / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s")
    return 0
