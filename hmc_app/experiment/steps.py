"""The steps of an experiment and their content keys.

`plan_steps` turns an `ExperimentConfig` into the ordered steps that make its results:

* ``demos``: one per data role and variation, scripted episodes recorded as MCAP;
* ``dataset``: one per data role and size, built from the first N episodes;
* ``train``: one per training, data size and training seed (`hmc train`);
* ``eval``: one per variant, data size and training seed, the seeded trials.

A step's key is the SHA-256 of what decides its output: its parameters, the keys of the
steps it reads, and the key of the code it runs (`hmc_app.code_key.modules_key`). Its output lives in
``WORK/KIND/NAME-KEY`` and counts as made once that folder holds ``done.json`` with the key,
so a rerun skips every step whose inputs and code are unchanged, and a changed setting or
module makes a new folder beside the old one rather than overwriting it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hmc_app.code_key import modules_key
from hmc_app.experiment.experiment_config import ExperimentConfig
from hmc_app.experiment.variants import TRAININGS, VARIANTS, Training

__all__ = ["Step", "StepKind", "plan_steps", "main_size", "DONE"]

StepKind = Literal["demos", "dataset", "train", "eval"]

#: The marker a finished step leaves in its folder.
DONE = "done.json"

#: Per step kind, the modules whose code (with all they import) decides its output; a
#: training is run by `hmc train`, whose command line only fills `TrainConfig`.
CODE: dict[str, tuple[str, ...]] = {
    "demos": ("hmc_app.demos.demos", "hmc_app.record._writer_process"),  # the recorder writes from a process of its own
    "dataset": ("hmc_app.dataset.build",),
    "train": ("hmc_app.policy.train", "hmc_app.policy.config"),
    "eval": ("hmc_app.policy.evaluate", "hmc_app.policy.rollout"),
}


@dataclass(frozen=True)
class Step:
    """kind; name: unique in the experiment ("train/finetune-multi40-s0"); params: what
    decides the output (JSON values); needs: names of the steps it reads; key: 16 hex
    digits; folder: where its output goes; info: what the runner and the report need to
    know about it (role, variation, size, training, variant, seed), not part of the key."""

    kind: StepKind
    name: str
    params: dict[str, Any]
    needs: tuple[str, ...]
    key: str
    folder: Path
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def done(self) -> bool:
        marker = self.folder / DONE
        if not marker.is_file():
            return False
        try:
            return json.loads(marker.read_text()).get("key") == self.key
        except (json.JSONDecodeError, OSError):
            return False


def main_size(config: ExperimentConfig, role: str) -> int | None:
    """The size of a data role's main dataset (None: every episode)."""
    return config.data[role].sizes[-1]


def _size_tag(size: int | None) -> str:
    return "all" if size is None else str(size)


class _Planner:
    def __init__(self, config: ExperimentConfig) -> None:
        self.config = config
        self.steps: dict[str, Step] = {}
        self._code = {kind: modules_key(roots) for kind, roots in CODE.items()}

    def add(self, kind: StepKind, name: str, params: dict, needs: list[str], **info) -> str:
        name = f"{kind}/{name}"
        if name in self.steps:
            return name
        blob = json.dumps(
            {
                "kind": kind,
                "params": params,
                "needs": [self.steps[n].key for n in needs],
                "code": self._code[kind],
            },
            sort_keys=True,
        )
        key = hashlib.sha256(blob.encode()).hexdigest()[:16]
        folder = self.config.work / kind / f"{name.split('/', 1)[1]}-{key}"
        self.steps[name] = Step(kind, name, params, tuple(needs), key, folder, info)
        return name

    def demos(self, role: str) -> list[str]:
        d = self.config.data[role]
        out = []
        for variation in d.variations:
            params = {
                "task": self.config.task,
                "experts": role,
                "variation": variation,
                "episodes": d.episodes,
                "seed": d.seed,
                "camera_every": d.camera_every,
                "push": None if d.push is None else [d.push_force, d.push_rate, d.push_duration, d.push_hands],
                "max_seconds": d.max_seconds,
            }
            out.append(self.add("demos", f"{role}-{variation}", params, [], role=role, variation=variation))
        return out

    def dataset(self, role: str, size: int | None) -> str:
        d = self.config.data[role]
        params = {
            "position_only": d.builds_position_only,
            "successful_only": d.successful_only,
            "count": size,
            "variations": list(d.variations),
        }
        return self.add("dataset", f"{role}{_size_tag(size)}", params, self.demos(role), role=role, size=size)

    def train(self, training: Training, size: int | None, seed: int) -> str:
        r = self.config.recipe
        needs = [self.dataset(training.data, size)]
        init = None
        if training.init is not None:
            base = TRAININGS[training.init]
            init = self.train(base, main_size(self.config, base.data), seed)
            needs.append(init)
        norm = None
        if r.normalization == "pretraining" and training.stage != "finetune" and training.data != "position":
            if "position" in self.config.data:
                norm = self.dataset("position", main_size(self.config, "position"))
                needs.append(norm)
        pretraining = training.stage == "pretrain"
        steps = (r.pretrain_steps or r.steps) if pretraining else r.steps
        args = [
            f"--stage={training.stage}",
            f"--model={training.model}",
            f"--size={r.size}",
            f"--steps={steps}",
            f"--batch-size={r.batch_size}",
            f"--lr={r.lr!r}",
            f"--lr-schedule={r.lr_schedule}",
            f"--weight-decay={r.weight_decay!r}",
            f"--augment-shift={r.augment_shift}",
            f"--proprio-noise={r.proprio_noise!r}",
            f"--val-fraction={r.val_fraction!r}",
            f"--val-every={r.val_every}",
            f"--save-every={r.val_every}",
            f"--val-samples={r.val_samples}",
            f"--seed={seed}",
        ]
        if training.stage == "finetune":
            args.append(f"--trunk-lr-scale={r.trunk_lr_scale!r}")
        else:
            if r.time_input:
                args += ["--time-input", f"--time-frequencies={r.time_frequencies}"]
        if not pretraining:
            args.append(f"--lambda-router={r.lambda_router!r}")
        if training.router is not None:
            args.append(f"--router={training.router}")
        name = f"{training.name}-{training.data}{_size_tag(size)}-s{seed}"
        info = {"training": training.name, "size": size, "seed": seed, "dataset": needs[0], "init": init, "norm": norm}
        return self.add("train", name, {"args": args, "checkpoint": r.checkpoint}, needs, **info)

    def evaluation(self, variant: str, size: int | None, seed: int) -> str:
        v = VARIANTS[variant]
        training = TRAININGS[v.training]
        train = self.train(training, size, seed)
        e = self.config.evaluation
        params = {
            "task": self.config.task,
            "routing": v.routing,
            "variations": list(e.variations),
            "trials": e.trials,
            "seed0": e.seed0,
            "max_seconds": e.max_seconds,
            "execute": e.execute,
        }
        name = f"{variant}-{training.data}{_size_tag(size)}-s{seed}"
        return self.add("eval", name, params, [train], variant=variant, size=size, seed=seed, train=train)


def plan_steps(config: ExperimentConfig) -> list[Step]:
    """Every step of the experiment, each after the steps it reads: the main table's
    variants at each data role's main size, the sweep's also at every smaller size of the
    data their last training reads, each for every training seed."""
    p = _Planner(config)
    for seed in config.recipe.seeds:
        for variant in config.variants:
            role = TRAININGS[VARIANTS[variant].training].data
            sizes = config.data[role].sizes if variant in config.sweep else (main_size(config, role),)
            for size in sizes:
                p.evaluation(variant, size, seed)
    order = {"demos": 0, "dataset": 1, "train": 2, "eval": 3}
    steps = list(p.steps.values())
    # Stable by kind: demos, datasets, then trainings in the order planned (a pretraining
    # before the fine-tuning that starts from it), then evaluations.
    return sorted(steps, key=lambda s: order[s.kind])
