"""Train a tiny HMC-Policy on scripted demonstrations

The whole pipeline at toy size: a few scripted lift_bottle episodes are recorded as MCAP
(with head-camera images at 10 Hz), built into a training dataset (samples at the policy rate,
unified actions with masks, router targets, action chunks), and a tiny HMC-Policy trains
on it for a few steps. The stage is "scratch": the fine-tuning objective (L1 on the blended
action, plus lambda times the KL divergence of the router from its target) starting from
random weights. The example prints the losses from the run's `log.jsonl`. The checkpoint
lands in `<out>/run/best`, and example 05 can roll it out (`--checkpoint`). A policy this
small, trained this briefly, is not expected to succeed at the task.

Run:
    .venv/bin/python examples/04_train_tiny_policy.py [--episodes 2] [--max-seconds 3] [--steps 30] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path

from hmc_app.headless import use_egl_without_display

use_egl_without_display()

from hmc_app.dataset import build_dataset, load_dataset
from hmc_app.demos import run_episode
from hmc_app.policy import TrainConfig, model_config
from hmc_app.policy.train import train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="scripted episodes to record (seeds 0, 1, ...)")
    parser.add_argument(
        "--max-seconds",
        type=float,
        default=None,
        help="cut each episode after this much simulated time [s] (default: until it ends)",
    )
    parser.add_argument("--steps", type=int, default=30, help="training steps")
    parser.add_argument("--out", type=Path, default=None, help="folder for everything (default: a new temp dir)")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="hmc_example_04_"))

    recordings = []
    for seed in range(args.episodes):
        result = run_episode(
            "lift_bottle", "multi", "seen", seed, out=out / "recordings", max_time=args.max_seconds, camera_every=50
        )  # 10 Hz images, as `hmc demos` records
        print(f"episode seed {seed}: {result.duration:.1f} s, success {result.success}, {result.path}")
        recordings.append(result.path)

    dataset_dir = build_dataset(recordings, out / "dataset", rate=25.0, image_size=32, chunk=4, overwrite=True)
    dataset = load_dataset(dataset_dir)
    print(
        f"dataset: {len(dataset)} samples in {len(dataset.episodes)} episodes, action vector of "
        f"{dataset.layout.size} entries"
    )

    shutil.rmtree(out / "run", ignore_errors=True)  # a rerun into the same --out trains afresh
    config = TrainConfig(
        dataset=str(dataset_dir),
        out=str(out / "run"),
        stage="scratch",
        steps=args.steps,
        batch_size=8,
        lr=1e-3,
        val_fraction=0.5 if args.episodes > 1 else 0.0,
        val_every=max(1, args.steps // 3),
        save_every=args.steps,
        threads=1,
        quiet=True,
    )
    run = train(config, model_config("tiny"))
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    for record in log:
        if record["step"] != 1 and "val_loss" not in record:
            continue
        val = f", val loss {record['val_loss']:.4f}" if not math.isnan(record.get("val_loss", math.nan)) else ""
        print(
            f"step {record['step']:4d}: loss {record['loss']:.4f} (action L1 {record['action_l1']:.4f}, "
            f"router KL {record['router_kl']:.4f}, WBC L1 {record['wbc_l1']:.4f}){val}"
        )
    print(f"final loss: {log[-1]['loss']:.4f}")
    print(f"checkpoint: {run / 'best'}")


if __name__ == "__main__":
    main()
