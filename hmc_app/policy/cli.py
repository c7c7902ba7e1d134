"""`hmc train` (plugged into `hmc_app.cli`); torch is imported only when the command runs."""

from __future__ import annotations

import argparse
import math
import os

__all__ = ["register"]

from hmc_app.cli_options import (
    add_backend_options,
    add_dataclass_options,
    backend_of,
    default_of,
    parse_dataclass,
    split_names,
)
from hmc_app.policy.bench import bench_policy
from hmc_app.policy.config import (
    MAX_TIME_TOKEN,
    ROUTER_MODES,
    ROUTINGS,
    SIZES,
    TIME_FREQUENCIES,
    HMCPolicyConfig,
    TrainConfig,
    model_config,
)
from hmc_app.policy.evaluate import evaluate
from hmc_app.policy.rollout_bench import bench_rollouts
from hmc_app.vocabulary import TASK_NAMES, VARIATIONS

_TRAIN_HELP = {
    "dataset": "a dataset built by `hmc data build`",
    "out": "run directory",
    "stage": "training stage (default %(default)s)",
    "init": "checkpoint to start from (the pretrained one, for finetune)",
    "steps": "optimizer steps (default %(default)s)",
    "batch_size": "samples per step and process (default %(default)s)",
    "lr": "learning rate (default %(default)s)",
    "trunk_lr_scale": "trunk learning-rate factor in finetune (default %(default)s)",
    "weight_decay": "AdamW weight decay (default %(default)s)",
    "val_fraction": "share of the episodes held out for validation (default %(default)s)",
    "val_every": "steps between validation passes (default %(default)s)",
    "save_every": "steps between checkpoints (default %(default)s)",
    "seed": "random seed (default %(default)s)",
    "threads": "torch threads per process (0: cores / processes; default %(default)s)",
    "resume": "continue from RUN/last",
    "quiet": "no progress bar",
    "router": "inference routing stored in the checkpoint (default: position after pretrain, soft otherwise; "
    "argmax for ACT meta's hard switch)",
    "lambda_router": "weight of the router's KL term in finetune/scratch (default "
    f"{default_of(HMCPolicyConfig, 'lambda_router')}, or the --init checkpoint's)",
    "augment_shift": "random-shift image augmentation: translate each training image by up to PX pixels "
    "(edges repeated; 0: none; default %(default)s)",
    "proprio_noise": "observation-noise augmentation: add Gaussian noise of S standard deviations to each "
    "training sample's proprioception (not to the time; 0: none; default %(default)s)",
    "val_samples": "held-out samples per validation pass, evenly spaced over every held-out episode "
    "(0: all; default %(default)s)",
    "normalize_with": "a dataset whose statistics normalise a new model (pretrain, scratch), the action "
    "entries it lacks taking the training dataset's (default: the training dataset's own)",
    "lr_schedule": "learning rate over the run: constant, or cosine: from --lr down to 1 %% of it at the last "
    "step (each parameter group keeps its factor; default %(default)s)",
}


_EXECUTE_HELP = "chunk steps played before the policy predicts again (default: the whole chunk)"
_ENSEMBLE_HELP = (
    "ACT's temporal ensembling: predict a chunk at every step and average the overlapping predictions "
    "with weights exp(-M i), i = 0 the oldest (ACT uses 0.01; 0: plain mean)"
)


def register(subparsers, bench_subparsers) -> None:
    tp = subparsers.add_parser(
        "train",
        help="train the HMC-Policy or a baseline on a dataset",
        description="Two-stage training of the HMC-Policy: --stage pretrain (trunk, tokenizers, position and "
        "whole-body heads on position-only data), --stage finetune (everything, from --init, the trunk "
        "at a reduced learning rate; L1 on the blended action + lambda KL on the router), --stage scratch "
        "(the fine-tuning objective from random weights). Writes RUN/last and RUN/best checkpoints "
        "(safetensors + JSON) and RUN/log.jsonl. Runs under `torchrun --nproc_per_node N -m hmc_app.cli "
        "train ...` with DistributedDataParallel unchanged.",
    )
    add_dataclass_options(
        tp,
        TrainConfig,
        _TRAIN_HELP,
        required=("dataset", "out"),
        metavars={
            "dataset": "DIR",
            "out": "RUN",
            "init": "CKPT",
            "lambda_router": "L",
            "augment_shift": "PX",
            "proprio_noise": "S",
            "val_samples": "N",
            "normalize_with": "DIR",
        },
    )
    tp.add_argument("--size", default="cpu", choices=SIZES, help="model size (default %(default)s; gpu is larger)")
    tp.add_argument(
        "--model",
        default="hmc",
        choices=("hmc", "act"),
        help="hmc: one head per expert and a soft router; act: one head for every field of the unified "
        "action, the router only names the mode (the ACT baselines)",
    )
    tp.add_argument(
        "--time-input",
        action="store_true",
        help="the policy also observes the time since the episode started (pretrain and scratch; "
        "finetune keeps its --init checkpoint's choice)",
    )
    tp.add_argument(
        "--time-frequencies",
        type=int,
        default=TIME_FREQUENCIES,
        metavar="N",
        help="with --time-input: sinusoid frequencies of the time token (periods 0.5 s x 2^k, "
        "k < N; default %(default)s; 0: the time is only a proprioception entry)",
    )
    tp.set_defaults(func=_train)

    rp = subparsers.add_parser(
        "rollout",
        help="run a trained policy on a task scene",
        description="Run a policy checkpoint through the HMC-Controller on a task scene until "
        "success, failure or the time limit; prints the result and can record it.",
    )
    rp.add_argument("--checkpoint", required=True, help="checkpoint directory (RUN/best)")
    rp.add_argument("--task", default="lift_bottle", help="task scene (default %(default)s)")
    rp.add_argument("--variation", default="seen", help=f"{' or '.join(VARIATIONS)} (default %(default)s)")
    rp.add_argument("--seed", type=int, default=0, help="scene seed (default %(default)s)")
    rp.add_argument(
        "--router",
        default=None,
        choices=ROUTINGS,
        help="override the checkpoint's routing mode (hard: argmax with the controller's hard switch)",
    )
    rp.add_argument("--record", default=None, metavar="NAME", help="record the rollout as recordings/NAME.mcap")
    rp.add_argument(
        "--max-seconds", type=float, default=None, help="cap the simulated time (default: the task's own time limit)"
    )
    rp.add_argument("--execute", type=int, default=None, metavar="K", help=_EXECUTE_HELP)
    rp.add_argument("--ensemble", type=float, default=None, metavar="M", help=_ENSEMBLE_HELP)
    rp.set_defaults(func=_rollout)

    ep = subparsers.add_parser(
        "eval",
        help="evaluate policies over seeded trials and write the tables",
        description="Seeded trials of each variant on each task and variation, in parallel "
        "worker processes; writes Table II (success per task) and Table I "
        "(seen/unseen, drawer insertion and pulling) as Markdown and CSV.",
    )
    ep.add_argument(
        "--variants",
        required=True,
        nargs="+",
        metavar="NAME=CKPT[:ROUTER]",
        help="policies to evaluate; ':argmax' evaluates a checkpoint without soft routing, ':hard' the same "
        "with the controller's hard switch (no weight filter), ':position' with the position expert only, "
        "':soft' with soft routing (default: the checkpoint's own)",
    )
    ep.add_argument("--tasks", default=",".join(TASK_NAMES), help="comma-separated tasks (default %(default)s)")
    ep.add_argument(
        "--variation", default=",".join(VARIATIONS), help="comma-separated variation sets (default %(default)s)"
    )
    ep.add_argument(
        "--trials",
        type=int,
        default=default_of(evaluate, "trials"),
        help="trials per variant, task and variation (default %(default)s)",
    )
    ep.add_argument(
        "--seed0", type=int, default=default_of(evaluate, "seed0"), help="first trial seed (default %(default)s)"
    )
    ep.add_argument(
        "--workers", type=int, default=default_of(evaluate, "workers"), help="worker processes (default %(default)s)"
    )
    add_backend_options(ep)
    ep.add_argument(
        "--out",
        default="eval_results",
        help="folder for the tables; its trials.csv keeps the trials already there that this run does not redo",
    )
    ep.add_argument("--max-seconds", type=float, default=None, help="cap each trial's simulated time")
    ep.add_argument("--execute", type=int, default=None, metavar="K", help=_EXECUTE_HELP)
    ep.add_argument("--ensemble", type=float, default=None, metavar="M", help=_ENSEMBLE_HELP)
    ep.add_argument(
        "--resume",
        action="store_true",
        help="reuse the trials already in OUT/trials.csv that match a planned one (same variant name, weights, "
        "checkpoint, router, chunk playing, task, variation, seed and time cap) and run only the rest",
    )
    ep.set_defaults(func=_eval)

    xp = subparsers.add_parser(
        "export",
        help="export a policy for deployment (onnx)",
        description="Export a trained policy for deployment: `hmc export onnx CHECKPOINT --out FILE.onnx` writes "
        "its inference step (one observation in, the de-normalised action chunk out, normalisation included) "
        "as ONNX, and FILE.json describing every input and output.",
    )
    xsub = xp.add_subparsers(dest="export_format", metavar="FORMAT")
    xsub.required = True
    ox = xsub.add_parser("onnx", help="ONNX model + JSON description", description="ONNX model + JSON description.")
    ox.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint directory (RUN/best, or a folder in models/)")
    ox.add_argument("--out", default=None, metavar="FILE", help="the .onnx file (default: NAME.onnx here)")
    ox.add_argument(
        "--router", default=None, choices=ROUTER_MODES, help="routing to bake in (default: the checkpoint's)"
    )
    ox.set_defaults(func=_export_onnx)

    bp = bench_subparsers.add_parser(
        "policy",
        help="policy inference latency and training throughput (CPU)",
        description="Inference latency p50/p95 for one observation and training samples "
        "per second, with the dataset's action and proprioception sizes.",
    )
    bp.add_argument(
        "--size", default=default_of(bench_policy, "size"), choices=SIZES, help="policy size (default %(default)s)"
    )
    bp.add_argument(
        "--threads",
        type=int,
        default=default_of(bench_policy, "threads"),
        help="torch threads (0: torch's default; default %(default)s)",
    )
    bp.add_argument(
        "--time-frequencies",
        type=int,
        default=default_of(bench_policy, "time_token"),
        metavar="N",
        help="time input with a Fourier time token of N frequencies, as the shipped drawer and wipe "
        f"models have ({TIME_FREQUENCIES}; default %(default)s: no time input, as the shipped "
        "bottle model)",
    )
    bp.set_defaults(func=_bench)

    br = bench_subparsers.add_parser(
        "rollout",
        help="evaluation throughput: one seeded trial per checkpoint",
        description="One trial of each checkpoint as hmc eval runs it (one process, torch on one thread): its "
        "simulated and wall time, real-time factor, the network's share, and trials per minute per core.",
    )
    br.add_argument(
        "--models",
        nargs="+",
        default=None,
        metavar="TASK=CKPT",
        help="checkpoints and their tasks (default: the shipped models, each on the task its name ends with)",
    )
    br.add_argument(
        "--seed", type=int, default=default_of(bench_rollouts, "seed"), help="trial seed (default %(default)s)"
    )
    br.add_argument("--max-seconds", type=float, default=None, help="cap each trial's simulated time")
    br.set_defaults(func=_bench_rollout)


def _export_onnx(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hmc_app.errors import ConfigError
    from hmc_app.policy.export_onnx import export_onnx

    ckpt = Path(args.checkpoint)
    if not (ckpt / "model.safetensors").is_file():
        raise ConfigError(f"{ckpt}: not a checkpoint directory (no model.safetensors)")
    out = Path(args.out) if args.out else Path(f"{ckpt.resolve().name}.onnx")
    model, description = export_onnx(ckpt, out, router=args.router)
    print(f"exported: {model} ({model.stat().st_size / 1e6:.1f} MB), inputs and outputs in {description}")
    return 0


def _bench_rollout(args: argparse.Namespace) -> int:
    from hmc_app.errors import ConfigError
    from hmc_app.policy.rollout_bench import format_rollout_bench
    from hmc_app.sim.tasks import TASKS

    models = None
    if args.models:
        models = []
        for text in args.models:
            task, sep, path = text.partition("=")
            if not sep or task not in TASKS:
                raise ConfigError(f"--models takes TASK=CKPT with TASK one of {', '.join(TASKS)}; got {text!r}")
            models.append((task, path))
    _check_max_seconds(args.max_seconds)
    print(format_rollout_bench(bench_rollouts(models, seed=args.seed, max_seconds=args.max_seconds)))
    return 0


def _train(args: argparse.Namespace) -> int:
    from hmc_app.policy.train import train

    cfg = parse_dataclass(TrainConfig, args)
    if args.time_input and (args.init is not None or args.resume):
        _check_time_input_matches(args)
    if args.stage == "finetune" and args.init is None and not args.resume:
        from hmc_app.errors import ConfigError

        raise ConfigError("--stage finetune needs --init PRETRAINED_CHECKPOINT (or use --stage scratch)")
    if not 0 <= args.time_frequencies <= MAX_TIME_TOKEN:
        from hmc_app.errors import ConfigError

        raise ConfigError(
            f"--time-frequencies must be a whole number in 0..{MAX_TIME_TOKEN}, got {args.time_frequencies}"
        )
    time_token = args.time_frequencies if args.time_input else 0
    out = train(
        cfg,
        model_config(args.size).replace(
            single_head=args.model == "act", time_input=args.time_input, time_token=time_token
        ),
    )
    if int(os.environ.get("RANK", "0")) == 0:  # once under torchrun
        print(f"trained: {out}/best, {out}/last; log {out}/log.jsonl")
    return 0


def _check_time_input_matches(args: argparse.Namespace) -> None:
    """finetune and --resume keep the checkpoint's own time input: `--time-input` (and its
    `--time-frequencies`) may be repeated when they match it, and are refused otherwise."""
    from pathlib import Path

    from hmc_app.errors import ConfigError
    from hmc_app.policy.checkpoint import read_config

    last = Path(args.out) / "last"
    ckpt = last if args.resume and last.is_dir() else (Path(args.init) if args.init is not None else None)
    if ckpt is None:
        return  # --resume of a run that has not saved yet: it starts anew with these flags
    config = read_config(ckpt)
    if not config.time_input:
        raise ConfigError(
            f"--time-input: {ckpt} was trained without the time input, and finetune and --resume "
            "keep the checkpoint's own choice (drop --time-input)"
        )
    if config.time_token != args.time_frequencies:
        raise ConfigError(
            f"--time-frequencies {args.time_frequencies}: {ckpt} has a time token of "
            f"{config.time_token} frequencies, which finetune and --resume keep"
        )


def _rollout(args: argparse.Namespace) -> int:
    from hmc_app.policy.rollout import ensemble_coefficient, load_routed, run_rollout
    from hmc_app.sim.tasks import make_task

    make_task(args.task, variation=args.variation, seed=args.seed)  # names checked before loading torch models
    ensemble_coefficient(args.ensemble, args.execute)
    _check_max_seconds(args.max_seconds)
    policy, controller = load_routed(args.checkpoint, args.router)
    r = run_rollout(
        policy,
        args.task,
        variation=args.variation,
        seed=args.seed,
        record_to=args.record,
        execute=args.execute,
        ensemble=args.ensemble,
        max_seconds=args.max_seconds,
        controller=controller,
    )
    stages = " ".join(f"{k}={'yes' if v else 'no'}" for k, v in r.stages.items())
    print(
        f"{r.task} ({r.variation}, seed {r.seed}): success={'yes' if r.success else 'no'} "
        f"failure={r.failure or '-'} {stages} after {r.duration:.1f} s; policy {r.inference_ms:.1f} ms/step"
    )
    return 0


def _check_max_seconds(value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        from hmc_app.errors import ConfigError

        raise ConfigError(f"--max-seconds must be a positive number of simulated seconds, got {value}")


def _eval(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hmc_app.errors import ConfigError
    from hmc_app.policy.evaluate import parse_variant, read_trials, write_tables
    from hmc_app.sim.tasks import TASKS, VARIATIONS

    tasks = split_names(args.tasks)
    variations = split_names(args.variation)
    for t in tasks:
        if t not in TASKS:
            raise ConfigError(f"unknown task {t!r}; valid: {', '.join(TASKS)}")
    for v in variations:
        if v not in VARIATIONS:
            raise ConfigError(f"unknown variation {v!r}; valid: {', '.join(VARIATIONS)}")
    if args.trials < 1:
        raise ConfigError("--trials must be at least 1")
    _check_max_seconds(args.max_seconds)
    variants = [parse_variant(v) for v in args.variants]
    from hmc_app.policy.rollout import ensemble_coefficient

    ensemble_coefficient(args.ensemble, args.execute)  # checked here, not in every worker
    previous = Path(args.out) / "trials.csv"
    earlier = read_trials(previous) if previous.is_file() else []  # an unreadable one stops here, untouched
    results = evaluate(
        variants,
        tasks,
        variations,
        trials=args.trials,
        seed0=args.seed0,
        max_seconds=args.max_seconds,
        done=earlier if args.resume else None,
        backend=backend_of(args),
        execute=args.execute,
        ensemble=args.ensemble,
    )
    paths = write_tables(results, args.out, keep=earlier)
    titles = {
        "table_success": "Table I: success rate [%] per task, all variations",
        "table_seen_unseen": "Table II: success rate [%] per task and variation",
    }
    for name, p in paths.items():
        print(f"{titles.get(name, name)} ({p.name})\n")
        print(p.read_text())
    print(f"tables and trials in {args.out}/")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from hmc_app.errors import ConfigError
    from hmc_app.policy.bench import format_policy_bench
    from hmc_app.policy.config import MAX_TIME_TOKEN

    if not 0 <= args.time_frequencies <= MAX_TIME_TOKEN:
        raise ConfigError(
            f"--time-frequencies must be a whole number in 0..{MAX_TIME_TOKEN}, got {args.time_frequencies}"
        )
    print(format_policy_bench(bench_policy(size=args.size, threads=args.threads, time_token=args.time_frequencies)))
    return 0
