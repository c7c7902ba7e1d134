"""The rows of the paper's tables as trainings and routings.

A variant is one training (`TRAININGS`: the model, the stage, the data it learns from, the
run it starts from) played with one routing at evaluation (`hmc_app.policy.config.ROUTINGS`).
Variants that share a training share its runs: "HMC (w/o soft routing)" is the HMC run
played with the router's argmax, "Stiff Policy" is the pretraining run itself.

Every training follows the experiment's one recipe (`Recipe`); what differs between rows
is only what defines them: the data (position-only, multi-expert, compliant), the model
(per-expert heads with a router, or ACT's single head), pretraining first or not, and the
routing.
"""

from __future__ import annotations

from dataclasses import dataclass

from hmc_app.errors import ConfigError

__all__ = ["Training", "Variant", "TRAININGS", "VARIANTS", "training_of"]


@dataclass(frozen=True)
class Training:
    """name; model: "hmc" (one head per expert and a soft router) or "act" (one head, the
    router names the mode); stage: `hmc train --stage`; data: the data role it learns from;
    init: the training it starts from (finetune); router: the routing its checkpoint
    carries."""

    name: str
    model: str
    stage: str
    data: str
    init: str | None = None
    router: str | None = None

    def chain(self) -> list[Training]:
        """This training and the ones it starts from, the first first."""
        return ([] if self.init is None else TRAININGS[self.init].chain()) + [self]


@dataclass(frozen=True)
class Variant:
    """name; label: the paper's row; training: a `TRAININGS` name; routing: at evaluation."""

    name: str
    label: str
    training: str
    routing: str


TRAININGS: dict[str, Training] = {
    t.name: t
    for t in (
        Training("pretrain", "hmc", "pretrain", "position"),
        Training("finetune", "hmc", "finetune", "multi", init="pretrain"),
        Training("scratch", "hmc", "scratch", "multi"),
        Training("act_pretrain", "act", "pretrain", "position"),
        Training("act_meta", "act", "scratch", "multi", router="argmax"),
        Training("compliant", "hmc", "scratch", "compliant"),
    )
}

VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("hmc", "HMC (ours)", "finetune", "soft"),
        Variant("hmc_no_soft_routing", "HMC (w/o soft routing)", "finetune", "argmax"),
        Variant("hmc_hard_switch", "HMC (w/o soft routing, hard switch)", "finetune", "hard"),
        Variant("hmc_scratch", "HMC (from scratch)", "scratch", "soft"),
        Variant("stiff", "Stiff Policy", "pretrain", "position"),
        Variant("act_vanilla", "ACT (vanilla)", "act_pretrain", "position"),
        Variant("act_meta", "ACT (meta)", "act_meta", "argmax"),
        Variant("compliant", "Compliant Policy", "compliant", "soft"),
    )
}


def training_of(variant: str) -> Training:
    """The training a variant plays."""
    if variant not in VARIANTS:
        raise ConfigError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
    return TRAININGS[VARIANTS[variant].training]
