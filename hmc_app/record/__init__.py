"""Episode recording: one MCAP file per episode (protobuf per-tick channels, JSON for the
rest, with the schemas Foxglove reads), written by `EpisodeRecorder` while the control loop runs, read back by
`read_episode`, checked by `check_recording` (`hmc record check`). The format is described
in `hmc_app.record.schema`.

Names are imported lazily, so `hmc_app.record.cli` (loaded by every `hmc` command) does not
pull in MuJoCo or the controller.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "EpisodeRecorder": "episode_recorder",
    "EpisodeMeta": "episode_meta",
    "RecordingError": "episode_meta",
    "recording_path": "episode_meta",
    "default_episode_name": "episode_meta",
    "robot_description_hash": "episode_meta",
    "DEFAULT_RECORDINGS_DIR": "episode_meta",
    "read_episode": "episode_reader",
    "check_recording": "check",
    "Episode": "episode_reader",
    "Series": "episode_reader",
    "ImageSequence": "episode_reader",
    "OperatorEvent": "episode_reader",
    "CheckReport": "check",
    "ChannelInfo": "check",
    "CHANNELS": "schema",
    "REQUIRED_CHANNELS": "schema",
    "SCHEMA_VERSION": "schema",
}
# Spelled out (not list(_EXPORTS)) so that type checkers read it; tests/test_tooling.py checks the two agree.
__all__ = [
    "EpisodeRecorder",
    "EpisodeMeta",
    "RecordingError",
    "recording_path",
    "default_episode_name",
    "robot_description_hash",
    "DEFAULT_RECORDINGS_DIR",
    "read_episode",
    "check_recording",
    "Episode",
    "Series",
    "ImageSequence",
    "OperatorEvent",
    "CheckReport",
    "ChannelInfo",
    "CHANNELS",
    "REQUIRED_CHANNELS",
    "SCHEMA_VERSION",
]

if TYPE_CHECKING:
    from hmc_app.record.check import ChannelInfo, CheckReport, check_recording
    from hmc_app.record.episode_meta import (
        DEFAULT_RECORDINGS_DIR,
        EpisodeMeta,
        RecordingError,
        default_episode_name,
        recording_path,
        robot_description_hash,
    )
    from hmc_app.record.episode_reader import Episode, ImageSequence, OperatorEvent, Series, read_episode
    from hmc_app.record.episode_recorder import EpisodeRecorder
    from hmc_app.record.schema import CHANNELS, REQUIRED_CHANNELS, SCHEMA_VERSION


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hmc_app.record' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"hmc_app.record.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
