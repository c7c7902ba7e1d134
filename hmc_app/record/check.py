"""`check_recording`: the cheap look at an episode file that `hmc record check` prints
(channels, message counts, duration, clean close, what was recovered)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from hmc_app.record import schema as S
from hmc_app.record.mcap_scan import scan_file, validate_scan

__all__ = ["ChannelInfo", "CheckReport", "check_recording"]


class ChannelInfo(NamedTuple):
    """One channel of a recording: its topic, schema name, message count and the robot times
    of its first and last message [s]."""

    topic: str
    schema: str
    messages: int
    first: float  # [s] robot time of the first message (log time relative to the start)
    last: float


@dataclass
class CheckReport:
    """What `hmc record check` prints for one file."""

    path: Path
    size: int
    closed_cleanly: bool
    chunks: int
    bad_chunks: int
    problem: str
    meta: dict[str, str]
    result: dict[str, str] | None
    channels: list[ChannelInfo]
    duration: float

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels)


def check_recording(path: str | Path) -> CheckReport:
    """Scan a file and say what is in it. Raises `RecordingError` for a file that is not
    an hmc episode (or cannot be read at all); a file that was not closed cleanly is
    reported with what its complete chunks hold."""
    scan = scan_file(path)
    meta = validate_scan(scan)
    start = int(meta.get("start_time_ns", "0") or 0)
    infos = []
    for cid, ch in sorted(scan.channels.items()):
        msgs = scan.messages.get(cid)
        times = msgs.log_time if msgs is not None else []
        schema = scan.schemas.get(ch.schema_id)
        first = (times[0] - start) / 1e9 if times else float("nan")
        last = (times[-1] - start) / 1e9 if times else float("nan")
        infos.append(ChannelInfo(ch.topic, schema.name if schema else "?", len(times), first, last))
    state = next((i for i in infos if i.topic == S.STATE), None)
    duration = (state.last - state.first) if state and state.messages else 0.0
    result = scan.metadata.get(S.RESULT_METADATA)
    return CheckReport(
        scan.path,
        scan.size,
        scan.footer and result is not None,
        scan.chunks,
        scan.bad_chunks,
        scan.problem,
        meta,
        result,
        infos,
        duration,
    )
