"""Demonstration data: scripted experts for the three tasks, the bulk runner behind
`hmc demos` and its random hand pushes (`hmc_app.data.hand_pushes`); the MCAP-to-dataset
builder (`hmc_app.data.dataset`) and the unified action layout
(`hmc_app.data.action_layout`).

Names are imported on first use, so `hmc_app.data.action_layout` (numpy only) does not load
the simulator."""

from __future__ import annotations

import importlib

__all__ = [
    "EXPERT_CLASSES",
    "EpisodeResult",
    "HandPushes",
    "KINDS",
    "PERCEPTION_NOISE",
    "PushConfig",
    "ScriptedExpert",
    "Segment",
    "format_rates",
    "make_expert",
    "run_demos",
    "run_episode",
]

_WHERE = {
    "EXPERT_CLASSES": "demos", "EpisodeResult": "demos", "format_rates": "demos", "make_expert": "demos",
    "run_demos": "demos", "run_episode": "demos",
    "KINDS": "scripted_expert", "PERCEPTION_NOISE": "scripted_expert", "ScriptedExpert": "scripted_expert",
    "Segment": "scripted_expert", "HandPushes": "hand_pushes", "PushConfig": "hand_pushes",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.data.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.data' has no attribute {name!r}")
