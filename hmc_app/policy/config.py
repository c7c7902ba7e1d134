"""Configuration of the HMC-Policy and its baselines (validated dataclasses).

Sizes default to a policy that trains on two CPU cores in tens of minutes on a few hundred
episodes; `HMCPolicyConfig.gpu()` gives a larger one.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Literal, get_args

from hmc_app.errors import ConfigError
from hmc_app.vocabulary import (
    EXPERTS,
    UNNAMED_OBSERVER_GAIN,
    UNNAMED_PALM_WRENCH_SOLVE,
    PalmEstimate,
    PalmWrenchSolve,
)

__all__ = [
    "HMCPolicyConfig",
    "RouterMode",
    "Stage",
    "LrSchedule",
    "ModelSize",
    "ROUTER_MODES",
    "ROUTINGS",
    "Routing",
    "MAX_TIME_TOKEN",
    "LR_SCHEDULES",
    "SIZES",
    "model_config",
    "STAGES",
    "TrainConfig",
    "TIME_FREQUENCIES",
]

#: Inference routing: "soft" blends the experts by the router's softmax; "argmax" uses
#: the router's top expert only (the "HMC w/o soft routing" ablation and ACT meta's hard
#: mode switch); "position" always routes to the position expert (policies trained on
#: position-only data, whose router never trained: stage-1 checkpoints, ACT vanilla, the
#: stiff policy).
RouterMode = Literal["soft", "argmax", "position"]
ROUTER_MODES: tuple[RouterMode, ...] = get_args(RouterMode)

#: How a rollout routes: a `RouterMode`, or "hard": the router's top expert with the
#: HMC-Controller in its hard-switch mode (`MetaControllerConfig.hard_switch`: one-hot
#: weights, no weight filter), the hard-routing ablation without the controller's smoothing.
Routing = Literal["soft", "argmax", "position", "hard"]
ROUTINGS: tuple[Routing, ...] = get_args(Routing)

#: Training stages: "pretrain" (position-only data, no router), "finetune" (from a
#: pretrained checkpoint, every head and the router), "scratch" (the fine-tuning objective
#: from random weights).
Stage = Literal["pretrain", "finetune", "scratch"]
STAGES: tuple[Stage, ...] = get_args(Stage)

#: Learning-rate schedules of a training run (`TrainConfig.lr_schedule`).
LrSchedule = Literal["constant", "cosine"]
LR_SCHEDULES: tuple[LrSchedule, ...] = get_args(LrSchedule)

#: Model sizes of `model_config`: "tiny" (tests and quick checks), "cpu" (two CPU cores),
#: "gpu" (`HMCPolicyConfig.gpu()`).
ModelSize = Literal["tiny", "cpu", "gpu"]
SIZES: tuple[ModelSize, ...] = get_args(ModelSize)

#: Sinusoid frequencies of the time token that `hmc train --time-input` gives a new model.
TIME_FREQUENCIES = 8

#: Most sinusoid frequencies of the time token (periods up to 0.5 s x 2^15, about 4.5 h).
MAX_TIME_TOKEN = 16


@dataclass(frozen=True)
class HMCPolicyConfig:
    """Model sizes and the action layout it predicts.

    image_size: square head-camera resolution [px]; vis_grid: the visual tokenizer's output
    grid (N_v = vis_grid^2 tokens); proprio_dim: proprioception vector length; n_prop_tokens:
    N_p; d_model, n_layers, n_heads, ff_dim, dropout: the Transformer trunk; chunk: actions
    predicted per step (action chunking); action_dim: the unified action length;
    expert_masks: per expert, which action entries it predicts (N_experts lists of 0/1 of
    length action_dim); wbc_dim: whole-body command length; head_hidden: expert/WBC MLP
    width; router: the inference routing, one of `ROUTER_MODES`; lambda_action, lambda_router: fine-tuning loss weights;
    experts: expert names (the meta-controller's order); single_head: one head predicts
    every field of the unified action, the router only names the mode (the ACT baselines);
    time_input: the time since the episode (in a rollout: the policy) started [s] is the
    last proprioception entry (normalised like the others), so a policy can tell apart
    states that look alike at different points of a long script (the wipe's raster passes
    the same hand positions going +y and -y; without it the L1-optimal action there is to
    stand still); time_token: with time_input, the number of sinusoid frequencies of a
    Fourier encoding of that time, fed to the trunk as a token of its own (0: none, the time
    is only a proprioception entry; see `HMCPolicy.time_features`); palm_wrench_solve: how
    the controller solved the palm wrenches of the training data's proprioception (the
    dataset's; a rollout plays the policy under the same solve); observer_gain: the momentum
    observer's gain K_o [1/s] behind those palm wrenches (the dataset's; a rollout plays the
    policy with the same gain)."""

    image_size: int = 96
    vis_grid: int = 4
    proprio_dim: int = 60
    n_prop_tokens: int = 4
    d_model: int = 128
    n_layers: int = 3
    n_heads: int = 4
    ff_dim: int = 256
    dropout: float = 0.1
    chunk: int = 16
    action_dim: int = 0
    expert_masks: tuple[tuple[int, ...], ...] = ()
    wbc_dim: int = 7
    head_hidden: int = 256
    router: RouterMode = "soft"
    lambda_action: float = 1.0
    lambda_router: float = 0.1
    experts: tuple[str, ...] = EXPERTS
    single_head: bool = False
    time_input: bool = False
    time_token: int = 0
    palm_wrench_solve: PalmWrenchSolve = UNNAMED_PALM_WRENCH_SOLVE
    observer_gain: float = UNNAMED_OBSERVER_GAIN
    action_names: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        PalmEstimate(self.palm_wrench_solve, self.observer_gain)  # refuses an unknown solve or a bad gain
        positive = (
            "image_size",
            "vis_grid",
            "proprio_dim",
            "n_prop_tokens",
            "d_model",
            "n_layers",
            "n_heads",
            "ff_dim",
            "chunk",
            "action_dim",
            "wbc_dim",
            "head_hidden",
        )
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ConfigError(f"HMCPolicyConfig.{name} must be a positive integer, got {v!r}")
        if self.d_model % self.n_heads:
            raise ConfigError("HMCPolicyConfig.d_model must be divisible by n_heads")
        if not 0 <= self.dropout < 1:
            raise ConfigError("HMCPolicyConfig.dropout must lie in [0, 1)")
        if self.router not in ROUTER_MODES:
            raise ConfigError(f"HMCPolicyConfig.router must be one of {', '.join(ROUTER_MODES)}")
        if len(self.expert_masks) != len(self.experts):
            raise ConfigError(f"HMCPolicyConfig.expert_masks needs one mask per expert ({len(self.experts)})")
        for name, mask in zip(self.experts, self.expert_masks):
            if len(mask) != self.action_dim or not set(mask) <= {0, 1}:
                raise ConfigError(f"HMCPolicyConfig.expert_masks[{name}] must be {self.action_dim} zeros and ones")
        if not isinstance(self.time_token, int) or not 0 <= self.time_token <= MAX_TIME_TOKEN:
            raise ConfigError(
                f"HMCPolicyConfig.time_token must be an integer in 0..{MAX_TIME_TOKEN}, got {self.time_token!r}"
            )
        if self.time_token and not self.time_input:
            raise ConfigError("HMCPolicyConfig.time_token needs time_input")
        if self.lambda_action < 0 or self.lambda_router < 0:
            raise ConfigError("HMCPolicyConfig.lambda_action and lambda_router must be >= 0")
        object.__setattr__(self, "expert_masks", tuple(tuple(int(x) for x in m) for m in self.expert_masks))

    @property
    def estimate(self) -> PalmEstimate:
        """The palm-wrench estimate the policy reads (its data's solve and observer gain)."""
        return PalmEstimate(self.palm_wrench_solve, self.observer_gain)

    @property
    def n_experts(self) -> int:
        return len(self.experts)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> HMCPolicyConfig:
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"policy config is not valid JSON: {exc.msg}") from None
        known = {f.name for f in fields(cls)}
        unknown = set(raw) - known
        if unknown:
            raise ConfigError(f"policy config has unknown fields: {', '.join(sorted(unknown))}")
        for key in ("expert_masks",):
            if key in raw:
                raw[key] = tuple(tuple(m) for m in raw[key])
        for key in ("experts", "action_names"):
            if key in raw:
                raw[key] = tuple(raw[key])
        return cls(**raw)

    def replace(self, **changes) -> HMCPolicyConfig:
        data = asdict(self)
        data.update(changes)
        return HMCPolicyConfig(**data)

    def gpu(self) -> HMCPolicyConfig:
        """A larger model for a GPU."""
        return self.replace(d_model=256, n_layers=6, n_heads=8, ff_dim=1024, head_hidden=512)


def model_config(size: str) -> HMCPolicyConfig:
    """The model configuration of a named size (one of `SIZES`), before the dataset's action
    layout and proprioception size are filled in (`policy_config_for` in training)."""
    if size not in SIZES:
        raise ConfigError(f"size must be one of {', '.join(SIZES)}, got {size!r}")
    base = HMCPolicyConfig(action_dim=1, expert_masks=((1,),) * 4)
    if size == "tiny":
        return base.replace(vis_grid=2, d_model=32, n_layers=1, n_heads=2, ff_dim=64, head_hidden=64, dropout=0.0)
    return base.gpu() if size == "gpu" else base


@dataclass(frozen=True)
class TrainConfig:
    """dataset: dataset directory; out: run directory; stage: pretrain|finetune|scratch;
    init: checkpoint to start from (finetune); steps, batch_size; lr [1/step units of
    AdamW]; trunk_lr_scale: trunk learning-rate factor in finetune; weight_decay;
    val_fraction: share of episodes held out; val_every, save_every: steps; seed;
    threads: torch threads per process (0: cores / processes); resume: continue from
    out/last; quiet: no progress bar; router: the inference routing the checkpoint carries
    (`ROUTER_MODES`; default "position" after pretraining, whose router never trained,
    else "soft"); lambda_router: the weight of the router's KL term (default: the model
    configuration's, 0.1 for a new model, the checkpoint's for `init`); augment_shift:
    random-shift image augmentation for training batches, up to this many pixels each way
    (0: none; see `shift_images`); proprio_noise: observation-noise augmentation, Gaussian
    noise of this many of the model's proprioception standard deviations added to each
    training sample's proprioception (the episode time excepted; 0: none): a policy
    trained on exact demonstration states learns to read the next target off the current
    joint velocities and palm wrenches, and in closed loop a deviation of a few standard
    deviations there sends it off the demonstrations within 2-3 s (the wipe); lr_schedule:
    "constant", or "cosine", lr(s) = lr (f + (1 - f) (1 + cos(pi (s - 1) / (steps - 1))) / 2)
    at step s = 1..steps with f = `hmc_app.policy.train.COSINE_FLOOR` (each group's lr scaled alike; see
    `lr_factor`); val_samples: held-out samples per validation pass, evenly spaced over
    every held-out episode (0: all of them); normalize_with: a dataset whose statistics
    normalise a new model's inputs and outputs (pretrain, scratch; default: the training
    dataset's), the action entries it holds no samples of taking the training dataset's,
    so that rows trained on different data can share one normalisation (the experiment's
    recipe: the pretraining data's)."""

    dataset: str
    out: str
    stage: Stage = "finetune"
    init: str | None = None
    steps: int = 2000
    batch_size: int = 32
    lr: float = 3e-4
    trunk_lr_scale: float = 0.1
    weight_decay: float = 1e-4
    val_fraction: float = 0.1
    val_every: int = 200
    save_every: int = 500
    seed: int = 0
    threads: int = 0
    resume: bool = False
    quiet: bool = False
    router: RouterMode | None = None
    lambda_router: float | None = None
    augment_shift: int = 0
    proprio_noise: float = 0.0
    lr_schedule: LrSchedule = "constant"
    val_samples: int = 2048
    normalize_with: str | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.val_samples, int) and self.val_samples >= 0):
            raise ConfigError(f"val_samples must be a whole number >= 0 (0: all), got {self.val_samples!r}")
        if self.normalize_with is not None and self.stage == "finetune":
            raise ConfigError(
                "normalize_with sets a new model's statistics (pretrain, scratch); finetune keeps its --init's"
            )
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if not (isinstance(self.proprio_noise, (int, float)) and 0 <= self.proprio_noise <= 5):
            raise ConfigError(
                f"proprio_noise must be a number of standard deviations in [0, 5], got {self.proprio_noise!r}"
            )
        if not (isinstance(self.augment_shift, int) and 0 <= self.augment_shift <= 16):
            raise ConfigError(f"augment_shift must be a whole number of pixels in [0, 16], got {self.augment_shift!r}")
        if self.lambda_router is not None and not self.lambda_router >= 0:
            raise ConfigError(f"lambda_router must be >= 0, got {self.lambda_router}")
        if self.router is not None and self.router not in ROUTER_MODES:
            raise ConfigError(f"router must be one of {', '.join(ROUTER_MODES)}, got {self.router!r}")
        if self.stage not in STAGES:
            raise ConfigError(f"stage must be one of {', '.join(STAGES)}, got {self.stage!r}")
        for name in ("steps", "batch_size", "val_every", "save_every"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be at least 1")
        if not (self.lr > 0 and self.trunk_lr_scale > 0):
            raise ConfigError("lr and trunk_lr_scale must be positive")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError("val_fraction must lie in [0, 1)")
