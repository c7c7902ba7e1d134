"""An experiment file: the data to generate, the shared training recipe, the variants and
their evaluation, as validated dataclasses read from TOML (`load_experiment`).

A file looks like this (every table but ``[data.*]`` may be left out; each default is
the dataclass field's)::

    task = "open_drawer"
    variants = ["hmc", "hmc_scratch", "stiff"]
    sweep = ["hmc", "hmc_scratch"]       # trained and evaluated at every multi count

    [data.position]                      # the roles: position, multi, compliant
    variations = ["seen", "unseen"]
    episodes = 80                        # per variation
    seed = 10000
    push_force = 15.0

    [data.multi]
    episodes = 50
    seed = 20000
    successful_only = true
    counts = [10, 20, 40]                # datasets of the first N (successful) episodes

    [recipe]
    steps = 2500
    seeds = [0, 1, 2]

    [evaluation]
    trials = 30

Relative paths (``work``, ``report``) are taken from the file's folder.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, get_args

from hmc_app.errors import ConfigError
from hmc_app.vocabulary import TASK_NAMES, VARIATIONS

__all__ = [
    "DataConfig",
    "Recipe",
    "EvaluationConfig",
    "ExperimentConfig",
    "load_experiment",
    "DATA_ROLES",
    "DataRole",
    "CHECKPOINT_RULES",
    "NORMALIZATIONS",
]

#: The demonstration sets an experiment can generate, each made by the scripted expert of
#: that kind (`hmc demos --experts`): position-only pretraining data, multi-expert data,
#: the single-stiffness compliant expert's data.
DataRole = Literal["position", "multi", "compliant"]
DATA_ROLES: tuple[DataRole, ...] = get_args(DataRole)

#: Which checkpoint of each training run is evaluated: the lowest validation loss, or the last.
CheckpointRule = Literal["best", "last"]
CHECKPOINT_RULES: tuple[CheckpointRule, ...] = get_args(CheckpointRule)

#: How every new model of the experiment is normalised: by the statistics of the position
#: (pretraining) data, the entries those lack from its own data ("pretraining"; fine-tuning
#: keeps its pretrained model's, so every row shares one rule), or by its own training data
#: alone ("own").
Normalization = Literal["pretraining", "own"]
NORMALIZATIONS: tuple[Normalization, ...] = get_args(Normalization)


@dataclass(frozen=True)
class DataConfig:
    """One demonstration set. variations: the variation sets drawn (each gets `episodes`
    episodes, seeds `seed`, `seed + 1`, ...); camera_every: control ticks between recorded
    head-camera images; push_*: random hand pushes (`hmc demos --push-*`; force 0: none);
    max_seconds: cap of each episode's simulated time (default: the task's time limit);
    position_only: build its dataset as position-only pretraining data (default: for the
    position role); successful_only: keep only the episodes that succeeded; counts: the
    dataset sizes built from it, each of the first N episodes (the first N successful ones
    with `successful_only`), taken in seed order and alternating between variations (empty:
    one dataset of every episode); the largest is the one the experiment's main table
    uses."""

    role: DataRole
    variations: tuple[str, ...] = ("seen",)
    episodes: int = 40
    seed: int = 0
    camera_every: int = 20
    push_force: float = 0.0
    push_rate: float = 0.5
    push_duration: float = 0.3
    push_hands: str = "both"
    max_seconds: float | None = None
    position_only: bool | None = None
    successful_only: bool = False
    counts: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.role not in DATA_ROLES:
            raise ConfigError(f"[data.{self.role}]: the data roles are {', '.join(DATA_ROLES)}")
        where = f"[data.{self.role}]"
        if not self.variations or any(v not in VARIATIONS for v in self.variations):
            raise ConfigError(f"{where} variations must be some of {', '.join(VARIATIONS)}, got {self.variations}")
        if len(set(self.variations)) != len(self.variations):
            raise ConfigError(f"{where} variations repeat: {self.variations}")
        _whole(where, "episodes", self.episodes, 1)
        _whole(where, "seed", self.seed, 0)
        _whole(where, "camera_every", self.camera_every, 0)
        try:
            _ = self.push
        except ConfigError as exc:
            raise ConfigError(f"{where} {exc}") from None
        if self.max_seconds is not None and not (math.isfinite(self.max_seconds) and self.max_seconds > 0):
            raise ConfigError(f"{where} max_seconds must be a positive number of seconds, got {self.max_seconds}")
        for n in self.counts:
            _whole(where, "counts", n, 1)
        if list(self.counts) != sorted(set(self.counts)):
            raise ConfigError(f"{where} counts must rise without repeats, got {list(self.counts)}")
        if self.counts and self.counts[-1] > self.total_episodes:
            raise ConfigError(
                f"{where} counts go up to {self.counts[-1]} but only {self.total_episodes} episodes are generated"
            )

    @property
    def push(self):
        """The episodes' hand pushes (`hmc_app.demos.hand_pushes.PushConfig`), None for none."""
        from hmc_app.demos.hand_pushes import PushConfig

        p = PushConfig(self.push_force, self.push_rate, self.push_duration, hands=self.push_hands)
        return p if self.push_force > 0 else None

    @property
    def total_episodes(self) -> int:
        return self.episodes * len(self.variations)

    @property
    def builds_position_only(self) -> bool:
        return self.role == "position" if self.position_only is None else bool(self.position_only)

    @property
    def sizes(self) -> tuple[int | None, ...]:
        """The dataset sizes built (None: every episode), the main one last."""
        return self.counts or (None,)


@dataclass(frozen=True)
class Recipe:
    """The training recipe every variant shares. size: model size (`hmc train --size`);
    steps: optimizer steps of every fine-tuning and from-scratch run; pretrain_steps: of
    the pretraining runs (default: `steps`); batch_size, lr, lr_schedule, trunk_lr_scale
    (fine-tuning), weight_decay, lambda_router (every run that trains a router),
    augment_shift [px], proprio_noise [standard deviations], val_fraction, val_every,
    val_samples: as `hmc train` takes them; time_input, time_frequencies: the new models'
    clock; checkpoint: which checkpoint of a run is evaluated (`CHECKPOINT_RULES`);
    normalization: `NORMALIZATIONS`; seeds: the training seeds, each variant trained once
    per seed; threads: torch threads per training process."""

    size: str = "tiny"
    steps: int = 2500
    pretrain_steps: int | None = None
    batch_size: int = 32
    lr: float = 1e-3
    lr_schedule: str = "constant"
    trunk_lr_scale: float = 1.0
    weight_decay: float = 1e-4
    lambda_router: float = 1.0
    augment_shift: int = 0
    proprio_noise: float = 0.0
    val_fraction: float = 0.1
    val_every: int = 250
    val_samples: int = 2048
    time_input: bool = True
    time_frequencies: int = 8
    checkpoint: CheckpointRule = "best"
    normalization: Normalization = "pretraining"
    seeds: tuple[int, ...] = (0, 1, 2)
    threads: int = 1

    def __post_init__(self) -> None:
        from hmc_app.policy.config import LR_SCHEDULES, SIZES, TrainConfig

        if self.size not in SIZES:
            raise ConfigError(f"[recipe] size must be one of {', '.join(SIZES)}, got {self.size!r}")
        if self.checkpoint not in CHECKPOINT_RULES:
            raise ConfigError(f"[recipe] checkpoint must be one of {', '.join(CHECKPOINT_RULES)}")
        if self.normalization not in NORMALIZATIONS:
            raise ConfigError(f"[recipe] normalization must be one of {', '.join(NORMALIZATIONS)}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"[recipe] lr_schedule must be one of {', '.join(LR_SCHEDULES)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"[recipe] seeds must be distinct whole numbers, got {list(self.seeds)}")
        for s in self.seeds:
            _whole("[recipe]", "seeds", s, 0)
        _whole("[recipe]", "threads", self.threads, 1)
        if not 0 <= self.time_frequencies <= 16:
            raise ConfigError(f"[recipe] time_frequencies must be in 0..16, got {self.time_frequencies}")
        for steps in (self.steps, self.pretrain_steps or self.steps):
            try:  # the fields hmc train checks, checked now rather than hours into a run
                TrainConfig(
                    "-",
                    "-",
                    steps=steps,
                    batch_size=self.batch_size,
                    lr=self.lr,
                    lr_schedule=self.lr_schedule,  # type: ignore[arg-type]
                    trunk_lr_scale=self.trunk_lr_scale,
                    weight_decay=self.weight_decay,
                    lambda_router=self.lambda_router,
                    augment_shift=self.augment_shift,
                    proprio_noise=self.proprio_noise,
                    val_fraction=self.val_fraction,
                    val_every=self.val_every,
                    val_samples=self.val_samples,
                )
            except ConfigError as exc:
                raise ConfigError(f"[recipe] {exc}") from None


@dataclass(frozen=True)
class EvaluationConfig:
    """variations: the variation sets every variant is evaluated on; trials: seeded trials
    per variant, training seed and variation (seeds `seed0`, `seed0 + 1`, ..., the same for
    every variant); max_seconds: cap of each trial's simulated time (default: the task's
    time limit); execute: chunk steps played before re-planning (default: the chunk)."""

    variations: tuple[str, ...] = ("seen", "unseen")
    trials: int = 30
    seed0: int = 1000
    max_seconds: float | None = None
    execute: int | None = None

    def __post_init__(self) -> None:
        if not self.variations or any(v not in VARIATIONS for v in self.variations):
            raise ConfigError(f"[evaluation] variations must be some of {', '.join(VARIATIONS)}")
        _whole("[evaluation]", "trials", self.trials, 1)
        _whole("[evaluation]", "seed0", self.seed0, 0)
        if self.max_seconds is not None and not (math.isfinite(self.max_seconds) and self.max_seconds > 0):
            raise ConfigError(f"[evaluation] max_seconds must be a positive number of seconds, got {self.max_seconds}")
        if self.execute is not None:
            _whole("[evaluation]", "execute", self.execute, 1)


@dataclass(frozen=True)
class ExperimentConfig:
    """task: the task scene; variants: the rows, names of `hmc_app.experiment.variants.VARIANTS`;
    sweep: variants also trained and evaluated at every smaller count of the data they
    train on (the headline plot: success against multi-expert demonstrations); data: the
    demonstration sets by role; work: folder of every step's output (content-keyed
    sub-folders); report: folder of the tables, plot and merged trials; name: the
    experiment's name (default: the file's); file: the file it was read from."""

    task: str
    data: dict[str, DataConfig]
    variants: tuple[str, ...]
    sweep: tuple[str, ...] = ()
    recipe: Recipe = field(default_factory=Recipe)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    work: Path = Path("work")
    report: Path = Path(".")
    name: str = "experiment"
    file: str = ""

    def __post_init__(self) -> None:
        from hmc_app.experiment.variants import VARIANTS, training_of

        if self.task not in TASK_NAMES:
            raise ConfigError(f"task must be one of {', '.join(TASK_NAMES)}, got {self.task!r}")
        if not self.variants:
            raise ConfigError("variants: name at least one")
        for v in (*self.variants, *self.sweep):
            if v not in VARIANTS:
                raise ConfigError(f"unknown variant {v!r}; valid: {', '.join(VARIANTS)}")
        if len(set(self.variants)) != len(self.variants):
            raise ConfigError(f"variants repeat: {list(self.variants)}")
        for v in self.sweep:
            if v not in self.variants:
                raise ConfigError(f"sweep: {v!r} is not one of the variants")
        for v in self.variants:
            for t in training_of(v).chain():
                if t.data not in self.data:
                    raise ConfigError(f"variant {v!r} trains on the {t.data} data: add a [data.{t.data}] table")


def _whole(where: str, name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{where} {name} must be a whole number >= {low}, got {value!r}")


def _build(cls, raw: dict, where: str, **extra):
    known = {f.name: f for f in fields(cls)}
    unknown = set(raw) - set(known)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {', '.join(sorted(unknown))}; valid: {', '.join(known)}")
    values = dict(raw)
    for name, f in known.items():
        if name in values and isinstance(values[name], list):
            values[name] = tuple(values[name])
        missing = f.default is MISSING and f.default_factory is MISSING
        if missing and name not in values and name not in extra:
            raise ConfigError(f"{where}: {name} is required")
    try:
        return cls(**values, **extra)
    except TypeError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_experiment(path: str | Path) -> ExperimentConfig:
    """The experiment of a TOML file (`ExperimentConfig`); `ConfigError` names what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no experiment file there")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    raw = dict(raw)
    data_raw = raw.pop("data", None)
    if not isinstance(data_raw, dict) or not data_raw:
        raise ConfigError(f"{path}: name the demonstrations in [data.ROLE] tables ({', '.join(DATA_ROLES)})")
    data = {}
    for role, table in data_raw.items():
        if role not in DATA_ROLES:
            raise ConfigError(f"{path}: [data.{role}]: the data roles are {', '.join(DATA_ROLES)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: data.{role} must be a table")
        data[role] = _build(DataConfig, table, f"{path}: [data.{role}]", role=role)
    recipe = _build(Recipe, raw.pop("recipe", {}), f"{path}: [recipe]")
    evaluation = _build(EvaluationConfig, raw.pop("evaluation", {}), f"{path}: [evaluation]")
    for key in ("work", "report"):
        if key in raw:
            raw[key] = path.parent / str(raw[key])
    raw.setdefault("work", path.parent / "work")
    raw.setdefault("report", path.parent)
    raw.setdefault("name", path.stem)
    if "file" in raw:
        raise ConfigError(f"{path}: unknown keys file")
    raw["file"] = str(path)
    return _build(ExperimentConfig, raw, str(path), data=data, recipe=recipe, evaluation=evaluation)
