"""Two-stage training of the HMC-Policy (and its baselines) on `hmc data build` datasets.

Stages (the paper's "Learning Algorithm"):

* ``pretrain``: only the tokenizers, trunk, position head and WBC head train (everything
  else is frozen: requires_grad False), on position-only data; L1 on the position head's
  fields and on the WBC command.
* ``finetune``: everything trains from a pretrained checkpoint, the trunk and tokenizers
  at `trunk_lr_scale` (default 0.1) times the learning rate; L1 on the blended action plus
  lambda * KL(router target || router).
* ``scratch``: the fine-tuning objective from random weights (the "from scratch" ablation).

Runs under ``torchrun --nproc_per_node N`` with DistributedDataParallel (gloo on CPU, nccl
on GPU) with no code change: each rank draws its own batches, gradients are averaged, and
rank 0 logs and saves. Logs are JSON lines (`log.jsonl`: step, losses, validation loss,
samples per second) a user can plot; checkpoints (`last/`, `best/`) are safetensors + JSON
(`hmc_app.policy.checkpoint`), and ``resume=True`` continues from `last/`.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from hmc_app.errors import ConfigError
from hmc_app.policy.checkpoint import load_policy, load_train_state, save_checkpoint
from hmc_app.policy.config import LR_SCHEDULES, HMCPolicyConfig, TrainConfig
from hmc_app.policy.hmc_policy import HMCPolicy
from hmc_app.vocabulary import UNNAMED_ESTIMATE, PalmEstimate

__all__ = [
    "TrainConfig",
    "train",
    "policy_config_for",
    "make_batch",
    "dataset_normalization",
    "action_stats_valid",
    "LR_SCHEDULES",
    "COSINE_FLOOR",
    "lr_factor",
    "episode_time",
    "shift_images",
]


#: The cosine schedule's last learning rate, as a fraction of the first.
COSINE_FLOOR = 0.01


def lr_factor(schedule: str, step: int, steps: int) -> float:
    """The learning-rate factor of step `step` (1..steps) of a run of `steps` (see
    `TrainConfig.lr_schedule`): 1 throughout for "constant"; for "cosine", 1 at the first
    step and `COSINE_FLOOR` at the last."""
    if schedule == "constant" or steps <= 1:
        return 1.0
    progress = min(max((step - 1) / (steps - 1), 0.0), 1.0)
    return COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5 * (1.0 + math.cos(math.pi * progress))


# -- data --------------------------------------------------------------------------------------
def policy_config_for(ds, base: HMCPolicyConfig | None = None) -> HMCPolicyConfig:
    """A policy configuration whose action layout, chunk and sizes match dataset `ds`."""
    base = base or HMCPolicyConfig(action_dim=1, expert_masks=((1,),) * 4)
    layout = ds.layout
    masks = tuple(tuple(int(x) for x in layout.head_mask(e)) for e in base.experts)
    image = ds.arrays["image"].shape[1]
    proprio = int(ds.arrays["proprio"].shape[1]) + (1 if base.time_input else 0)
    estimate = dataset_estimate(ds)
    return base.replace(
        action_dim=layout.size,
        expert_masks=masks,
        proprio_dim=proprio,
        chunk=int(ds.chunk),
        image_size=int(image),
        wbc_dim=int(ds.arrays["whole_body"].shape[1]),
        action_names=tuple(layout.names),
        palm_wrench_solve=estimate.solve,
        observer_gain=estimate.observer_gain,
    )


def dataset_estimate(ds) -> PalmEstimate:
    """What the palm wrenches of dataset `ds`'s proprioception are: their solve and the
    momentum-observer gain K_o [1/s] behind them (a dataset built before a key names it:
    `UNNAMED_ESTIMATE`'s part, the only one then)."""
    meta = ds.meta
    return PalmEstimate(
        str(meta.get("palm_wrench_solve", UNNAMED_ESTIMATE.solve)),  # type: ignore[arg-type]  (checked there)
        float(meta.get("observer_gain", UNNAMED_ESTIMATE.observer_gain)),
    )


def episode_time(ds, indices: np.ndarray) -> np.ndarray:
    """Time of samples `indices` since the first sample of their episode [s], float32."""
    indices = np.asarray(indices, dtype=np.int64)
    starts = np.array([e["start"] for e in ds.episodes], dtype=np.int64)[ds.arrays["episode_index"][indices]]
    return (ds.arrays["time"][indices] - ds.arrays["time"][starts]).astype(np.float32)


def dataset_normalization(ds, time_input: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(mean, std) for proprio, action and whole-body from the dataset's statistics (mean 0,
    std 1 for entries the dataset never marks valid; `action_stats_valid` says which);
    time_input: the episode time's mean and std appended to proprio's."""
    out = {}
    for name in ("proprio", "action"):
        v = ds.stats_vector(name)
        out[name] = (np.where(v["count"] > 0, v["mean"], 0.0), np.where(v["count"] > 0, v["std"], 1.0))
    if time_input:
        t = episode_time(ds, np.arange(len(ds)))
        out["proprio"] = tuple(np.append(x, y) for x, y in zip(out["proprio"], (float(t.mean()), float(t.std()))))
    wb = ds.layout["whole_body"].slice
    out["wbc"] = (out["action"][0][wb], out["action"][1][wb])
    return out


def action_stats_valid(ds) -> np.ndarray:
    """1 for the action entries the dataset holds valid samples of, else 0."""
    return (ds.stats_vector("action")["count"] > 0).astype(np.float32)


def shift_images(images: np.ndarray, shift: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """Random-shift augmentation (as in DrQ): each (H, W, 3) image padded by `shift` pixels
    (edge pixels repeated) and cropped back to H x W at a random offset, i.e. translated by
    (dy, dx) with |dy|, |dx| <= shift, independently per image."""
    if shift <= 0:
        return images
    n, h, w = images.shape[:3]
    rng = rng if rng is not None else np.random.default_rng()
    padded = np.pad(images, ((0, 0), (shift, shift), (shift, shift), (0, 0)), mode="edge")
    offsets = rng.integers(0, 2 * shift + 1, size=(n, 2))
    return np.stack([padded[i, dy : dy + h, dx : dx + w] for i, (dy, dx) in enumerate(offsets)])


def make_batch(
    ds,
    indices: np.ndarray,
    *,
    exclude: np.ndarray,
    time_input: bool = False,
    shift: int = 0,
    noise: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """Stack samples into the policy's batch. `exclude`: action entries no expert head
    predicts (the router's weights and the whole-body command, which have heads of their own);
    time_input: append each sample's episode time to its proprioception; shift: random-shift
    the images by up to this many pixels (`shift_images`, drawing from `rng`); noise: per
    proprioception entry (time included), the standard deviation of Gaussian noise added to
    it (raw units, drawing from `rng`)."""
    samples = [ds[int(i)] for i in indices]
    stack = lambda key: np.stack([s[key] for s in samples])  # noqa: E731
    action_mask = stack("action_chunk_mask") & ~exclude
    router_valid = stack("router_valid")
    chunk_valid = stack("action_chunk_valid")
    proprio = stack("proprio")
    if time_input:
        proprio = np.concatenate([proprio, episode_time(ds, indices)[:, None]], axis=1)
    if noise is not None:
        rng = rng if rng is not None else np.random.default_rng()
        proprio = (proprio + rng.standard_normal(proprio.shape) * noise).astype(np.float32)
    return {
        "image": torch.from_numpy(shift_images(stack("image"), shift, rng)),
        "proprio": torch.from_numpy(proprio),
        "action": torch.from_numpy(stack("action_chunk")),
        "action_mask": torch.from_numpy(action_mask),
        "wbc": torch.from_numpy(stack("whole_body_chunk")),
        "chunk_mask": torch.from_numpy(chunk_valid & router_valid[:, None]),
        "wbc_mask": torch.from_numpy(chunk_valid),
        "router_target": torch.from_numpy(stack("router_target_chunk")),
    }


def _split(ds, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    episodes = np.arange(len(ds.episodes))
    rng.shuffle(episodes)
    n_val = int(round(fraction * len(episodes))) if len(episodes) > 1 else 0
    val_eps = set(episodes[:n_val].tolist())
    index = np.asarray(ds.arrays["episode_index"])
    val = np.flatnonzero(np.isin(index, list(val_eps)))
    train = np.flatnonzero(~np.isin(index, list(val_eps)))
    return train, val


# -- the loop ----------------------------------------------------------------------------------
def _distributed() -> tuple[int, int]:
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _freeze_for(model: HMCPolicy, stage: str) -> list[dict]:
    heads, trunk = model.stage_parameters(stage)
    trainable = {id(p) for p in heads + trunk}
    for p in model.parameters():
        p.requires_grad_(id(p) in trainable)
    return [{"params": heads, "name": "heads"}, {"params": trunk, "name": "trunk"}]


def train(cfg: TrainConfig, model_config: HMCPolicyConfig | None = None, *, log=print) -> Path:
    """Run training; returns the run directory (with `last/`, `best/`, `log.jsonl`)."""
    from hmc_app.dataset.dataset import load_dataset

    rank, world = _distributed()
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // world))
    torch.manual_seed(cfg.seed + rank)
    ds = load_dataset(cfg.dataset)
    if len(ds) == 0:
        raise ConfigError(f"{cfg.dataset}: the dataset holds no samples")
    out = Path(cfg.out)
    if not cfg.resume and any((out / name).exists() for name in ("last", "best", "log.jsonl")):
        raise ConfigError(f"{out} already holds a training run: continue it with --resume or choose another --out")
    start_step = 0
    if cfg.resume and (out / "last").is_dir():
        model = load_policy(out / "last").train()
        start_step = int(json.loads((out / "last" / "meta.json").read_text()).get("step", 0))
    elif cfg.init is not None:
        model = load_policy(cfg.init).train()
        # Entries the pretraining data never held (the other experts' gains and forces) get
        # this dataset's scale; without it they would be learnt in raw units (hundreds of N/m).
        model.set_normalization(
            dataset_normalization(ds, model.config.time_input), action_valid=action_stats_valid(ds), only_unseen=True
        )
    else:
        model = HMCPolicy(policy_config_for(ds, model_config))
        _normalize_new_model(model, ds, cfg.normalize_with)
    if not (cfg.resume and (out / "last").is_dir()):
        model.config = model.config.replace(router=cfg.router or ("position" if cfg.stage == "pretrain" else "soft"))
        if cfg.lambda_router is not None:
            model.config = model.config.replace(lambda_router=float(cfg.lambda_router))
    data_estimate = dataset_estimate(ds)
    if model.config.estimate != data_estimate:
        raise ConfigError(
            f"the model reads palm wrenches of {model.config.estimate}, the dataset holds ones of "
            f"{data_estimate}: train on a dataset recorded with the same solve and observer gain"
        )
    if model.config.action_dim != ds.layout.size:
        raise ConfigError(
            f"the model predicts {model.config.action_dim} action entries, the dataset has {ds.layout.size}"
        )
    if model.config.proprio_dim != ds.arrays["proprio"].shape[1] + int(model.config.time_input):
        raise ConfigError(
            f"the model reads {model.config.proprio_dim} proprioception entries, the dataset gives "
            f"{ds.arrays['proprio'].shape[1]}" + (" plus the episode time" if model.config.time_input else "")
        )
    groups = _freeze_for(model, cfg.stage)
    trunk_scale = cfg.trunk_lr_scale if cfg.stage == "finetune" else 1.0
    groups[0]["lr"], groups[1]["lr"] = cfg.lr, cfg.lr * trunk_scale
    for g in groups:
        g["base_lr"] = g["lr"]  # the schedule scales this
    opt = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.resume and (out / "last").is_dir():
        load_train_state(out / "last", opt)
        for g in opt.param_groups:  # a run saved before schedules existed ran at its lr
            g.setdefault("base_lr", g["lr"])
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    exclude = ds.layout.group_mask("router") | ds.layout.group_mask("whole_body")
    train_idx, val_idx = _split(ds, cfg.val_fraction, cfg.seed)
    if len(train_idx) == 0:
        raise ConfigError("no training samples left after the validation split")
    rng = np.random.default_rng(cfg.seed * 1000 + rank)
    noise = None
    if cfg.proprio_noise > 0:  # in the model's own scale; never on the clock
        noise = cfg.proprio_noise * model.proprio_std.numpy().copy()
        if model.config.time_input:
            noise[-1] = 0.0
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=1))
    log_file = open(out / "log.jsonl", "a") if rank == 0 else None
    bar = None
    if rank == 0 and not cfg.quiet:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=start_step, desc=f"train {cfg.stage}", unit="step")
    best = _best_so_far(out) if cfg.resume else float("inf")
    t0, seen = time.perf_counter(), 0
    meta_base = {"stage": cfg.stage, "dataset": str(cfg.dataset), "world_size": world}
    for step in range(start_step + 1, cfg.steps + 1):
        batch = make_batch(
            ds,
            rng.choice(train_idx, size=cfg.batch_size),
            exclude=exclude,
            time_input=model.config.time_input,
            shift=cfg.augment_shift,
            noise=noise,
            rng=rng,
        )
        loss, info = net(batch, stage=cfg.stage)
        factor = lr_factor(cfg.lr_schedule, step, cfg.steps)
        for g in opt.param_groups:
            g["lr"] = g["base_lr"] * factor
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        seen += cfg.batch_size * world
        if rank != 0:
            continue
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{info['loss']:.3f}")
        record = {
            "step": step,
            **info,
            "lr": opt.param_groups[0]["lr"],
            "samples_per_s": seen / max(time.perf_counter() - t0, 1e-9),
        }
        if step % cfg.val_every == 0 or step == cfg.steps:
            record["val_loss"] = _validate(model, ds, val_idx, cfg, exclude)
            if record["val_loss"] < best:
                best = record["val_loss"]
                save_checkpoint(out / "best", model, meta={**meta_base, "step": step, "val_loss": best})
        assert log_file is not None  # opened on rank 0, the only rank past the `continue` above
        log_file.write(json.dumps(record) + "\n")
        log_file.flush()
        if step % cfg.save_every == 0 or step == cfg.steps:
            save_checkpoint(out / "last", model, meta={**meta_base, "step": step}, optimizer=opt)
    if bar is not None:
        bar.close()
    if log_file is not None:
        log_file.close()
        if not (out / "best").exists():
            save_checkpoint(out / "best", model, meta={**meta_base, "step": cfg.steps})
    if dist.is_initialized():
        dist.barrier()
    return out


@torch.no_grad()
def _validate(model: HMCPolicy, ds, val_idx: np.ndarray, cfg: TrainConfig, exclude: np.ndarray) -> float:
    if len(val_idx) == 0:
        return float("nan")
    model.eval()
    losses = []
    picked = validation_samples(val_idx, cfg.val_samples)
    for start in range(0, len(picked), cfg.batch_size):
        batch = make_batch(
            ds, picked[start : start + cfg.batch_size], exclude=exclude, time_input=model.config.time_input
        )
        losses.append(model(batch, stage=cfg.stage)[1]["loss"])
    model.train()
    return float(np.mean(losses))


def validation_samples(val_idx: np.ndarray, limit: int) -> np.ndarray:
    """At most `limit` of the held-out samples (0: all), evenly spaced over the whole list,
    so that every held-out episode weighs in (the list is in episode order)."""
    if limit <= 0 or len(val_idx) <= limit:
        return val_idx
    return val_idx[np.linspace(0, len(val_idx) - 1, limit).round().astype(int)]


def _best_so_far(out: Path) -> float:
    """The validation loss of a resumed run's `best/` checkpoint (inf when it has none), so a
    resumed run replaces it only with a better one."""
    meta = out / "best" / "meta.json"
    if not meta.is_file():
        return float("inf")
    loss = json.loads(meta.read_text()).get("val_loss")
    return float(loss) if isinstance(loss, (int, float)) and math.isfinite(loss) else float("inf")


def _normalize_new_model(model: HMCPolicy, ds, normalize_with: str | None) -> None:
    """A new model's statistics: those of `normalize_with` (a dataset) where it holds
    samples, the training dataset's elsewhere; the training dataset's alone by default."""
    time_input = model.config.time_input
    if normalize_with is None:
        model.set_normalization(dataset_normalization(ds, time_input), action_valid=action_stats_valid(ds))
        return
    from hmc_app.dataset.dataset import load_dataset

    ref = load_dataset(normalize_with)
    if ref.layout.size != ds.layout.size or ref.arrays["proprio"].shape[1] != ds.arrays["proprio"].shape[1]:
        raise ConfigError(
            f"normalize_with {normalize_with}: its action ({ref.layout.size}) and proprioception "
            f"({ref.arrays['proprio'].shape[1]}) sizes differ from the training dataset's "
            f"({ds.layout.size}, {ds.arrays['proprio'].shape[1]})"
        )
    model.set_normalization(dataset_normalization(ref, time_input), action_valid=action_stats_valid(ref))
    model.set_normalization(
        dataset_normalization(ds, time_input), action_valid=action_stats_valid(ds), only_unseen=True
    )
