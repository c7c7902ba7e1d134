"""`hmc train` (plugged into `hmc_app.cli`); torch is imported only when the command runs."""

from __future__ import annotations

import argparse

__all__ = ["register"]

SIZES = ("tiny", "cpu", "gpu")


def register(subparsers, bench_subparsers) -> None:
    tp = subparsers.add_parser(
        "train", help="train the HMC-Policy or a baseline on a dataset",
        description="Two-stage training of the HMC-Policy: --stage pretrain (trunk, tokenizers, position and "
                    "whole-body heads on position-only data), --stage finetune (everything, from --init, the trunk "
                    "at a reduced learning rate; L1 on the blended action + lambda KL on the router), --stage scratch "
                    "(the fine-tuning objective from random weights). Writes RUN/last and RUN/best checkpoints "
                    "(safetensors + JSON) and RUN/log.jsonl. Runs under `torchrun --nproc_per_node N -m hmc_app.cli "
                    "train ...` with DistributedDataParallel unchanged.")
    tp.add_argument("--dataset", required=True, help="a dataset built by `hmc data build`")
    tp.add_argument("--out", required=True, help="run directory")
    tp.add_argument("--stage", default="finetune", choices=("pretrain", "finetune", "scratch"), help="training stage")
    tp.add_argument("--init", default=None, help="checkpoint to start from (the pretrained one, for finetune)")
    tp.add_argument("--size", default="cpu", choices=SIZES, help="model size (default cpu; gpu is larger)")
    tp.add_argument("--steps", type=int, default=2000, help="optimizer steps (default 2000)")
    tp.add_argument("--batch-size", type=int, default=32, help="samples per step and process (default 32)")
    tp.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    tp.add_argument("--trunk-lr-scale", type=float, default=0.1, help="trunk learning-rate factor in finetune")
    tp.add_argument("--val-every", type=int, default=200, help="steps between validation passes")
    tp.add_argument("--save-every", type=int, default=500, help="steps between checkpoints")
    tp.add_argument("--seed", type=int, default=0, help="random seed")
    tp.add_argument("--threads", type=int, default=0, help="torch threads per process (0: cores / processes)")
    tp.add_argument("--resume", action="store_true", help="continue from RUN/last")
    tp.add_argument("--quiet", action="store_true", help="no progress bar")
    tp.set_defaults(func=_train)


def model_config(size: str):
    from hmc_app.policy.config import HMCPolicyConfig

    base = HMCPolicyConfig(action_dim=1, expert_masks=((1,),) * 4)
    if size == "tiny":
        return base.replace(vis_grid=2, d_model=32, n_layers=1, n_heads=2, ff_dim=64, head_hidden=64, dropout=0.0)
    return base.gpu() if size == "gpu" else base


def _train(args: argparse.Namespace) -> int:
    from hmc_app.policy.train import TrainConfig, train

    cfg = TrainConfig(dataset=args.dataset, out=args.out, stage=args.stage, init=args.init, steps=args.steps,
                      batch_size=args.batch_size, lr=args.lr, trunk_lr_scale=args.trunk_lr_scale,
                      val_every=args.val_every, save_every=args.save_every, seed=args.seed, threads=args.threads,
                      resume=args.resume, quiet=args.quiet)
    if args.stage == "finetune" and args.init is None and not args.resume:
        from hmc_app.errors import ConfigError

        raise ConfigError("--stage finetune needs --init PRETRAINED_CHECKPOINT (or use --stage scratch)")
    out = train(cfg, model_config(args.size))
    print(f"trained: {out}/best, {out}/last; log {out}/log.jsonl")
    return 0
