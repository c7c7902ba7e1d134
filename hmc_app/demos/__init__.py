"""Scripted demonstrations: the scripted experts of the three tasks
(`hmc_app.demos.scripted_expert` and one module per task), the bulk runner behind
`hmc demos` (`hmc_app.demos.demos`) and its random hand pushes (`hmc_app.demos.hand_pushes`).

Names are imported on first use, so importing the package loads neither the simulator nor
the IK."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hmc_app.demos.demos import EXPERT_CLASSES, EpisodeResult, make_expert, run_demos, run_episode
    from hmc_app.demos.hand_pushes import HandPushes, PushConfig
    from hmc_app.demos.scripted_expert import KINDS, PERCEPTION_NOISE, ScriptedExpert, Segment

__all__ = [
    "EXPERT_CLASSES",
    "EpisodeResult",
    "HandPushes",
    "KINDS",
    "PERCEPTION_NOISE",
    "PushConfig",
    "ScriptedExpert",
    "Segment",
    "make_expert",
    "run_demos",
    "run_episode",
]

_WHERE = {
    "EXPERT_CLASSES": "demos",
    "EpisodeResult": "demos",
    "make_expert": "demos",
    "run_demos": "demos",
    "run_episode": "demos",
    "KINDS": "scripted_expert",
    "PERCEPTION_NOISE": "scripted_expert",
    "ScriptedExpert": "scripted_expert",
    "Segment": "scripted_expert",
    "HandPushes": "hand_pushes",
    "PushConfig": "hand_pushes",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.demos.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.demos' has no attribute {name!r}")
