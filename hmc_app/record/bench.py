"""`hmc bench record`: what recording costs the 500 Hz loop.

A `ControlSession` runs the same scene in alternating blocks of `seconds` of robot time,
without and with an `EpisodeRecorder` attached, with a fresh `OperatorCommand` streamed
every `command_every` ticks (as the teleop page or a scripted expert would) and the head
camera rendered every `camera_every` ticks in both kinds of block (rendering is the
session's cost, not the recorder's). The loop rate is control ticks per second of wall
clock while the loop runs; the overhead is ``1 - with / without`` of the medians. The
recorder encodes and writes on its own thread, so the time `close()` takes to drain its
queue is reported separately (it is not spent inside the loop).
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RecordBenchResult", "bench_record", "format_record_bench"]


@dataclass(frozen=True)
class RecordBenchResult:
    """Rates in control ticks per second (medians over `repeats` blocks); overhead in %;
    close_s: median time close() took after a block; bytes_per_s: file size per second of
    robot time; queue_waits: times the loop had to wait for the writer (all blocks)."""

    task: str
    seconds: float
    repeats: int
    camera_every: int
    command_every: int
    ticks_per_s_without: float
    ticks_per_s_with: float
    overhead_percent: float
    close_s: float
    bytes_per_s: float
    images_per_s: float
    queue_waits: int


def bench_record(task: str = "lift_bottle", *, seconds: float = 2.0, repeats: int = 3, camera_every: int = 25,
                 command_every: int = 10, folder: str | Path | None = None) -> RecordBenchResult:
    from hmc_app.errors import ConfigError
    from hmc_app.record.episode_meta import EpisodeMeta
    from hmc_app.record.episode_recorder import EpisodeRecorder
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    if seconds <= 0 or repeats < 1 or camera_every < 0 or command_every < 1:
        raise ConfigError("hmc bench record: --seconds must be > 0, --repeats >= 1, --camera-every >= 0, --command-every >= 1")
    if camera_every:
        os.environ.setdefault("MUJOCO_GL", "egl")
    session = ControlSession(Simulation(task), camera_every=camera_every)
    base = session.hold_command()
    ticks = int(round(seconds / session.sim.control_dt))
    meta = EpisodeMeta.from_session(session, source="other", notes="hmc bench record")

    def block() -> float:
        t0 = time.perf_counter()
        for i in range(ticks):
            if i % command_every == 0:
                session.command(dataclasses.replace(base))
            session.step()
        return ticks / (time.perf_counter() - t0)

    block()  # warm-up: renderer, caches
    without, with_, closes, sizes, images, waits = [], [], [], [], [], 0
    with tempfile.TemporaryDirectory(prefix="hmc-bench-record-", dir=folder) as tmp:
        for r in range(repeats):
            without.append(block())
            rec = EpisodeRecorder(Path(tmp) / f"bench_{r}.mcap", meta=meta).attach(session)
            with_.append(block())
            t0 = time.perf_counter()
            path = rec.close()
            closes.append(time.perf_counter() - t0)
            sizes.append(path.stat().st_size / seconds)
            images.append(rec.images / seconds)
            waits += rec.queue_waits
            path.unlink()
    a, b = statistics.median(without), statistics.median(with_)
    return RecordBenchResult(task, seconds, repeats, camera_every, command_every, a, b, 100.0 * (1.0 - b / a),
                             statistics.median(closes), statistics.median(sizes), statistics.median(images), waits)


def format_record_bench(r: RecordBenchResult) -> str:
    cam = f"head camera every {r.camera_every} ticks" if r.camera_every else "no camera"
    return "\n".join([
        f"hmc bench record: {r.task}, {r.repeats} x {r.seconds:g} s blocks, {cam}, a new command every {r.command_every} ticks",
        "| | control ticks/s | real-time factor |",
        "|---|---|---|",
        f"| without recorder | {r.ticks_per_s_without:.0f} | {r.ticks_per_s_without / 500:.2f} |",
        f"| with recorder | {r.ticks_per_s_with:.0f} | {r.ticks_per_s_with / 500:.2f} |",
        f"overhead: {r.overhead_percent:+.1f} % of the loop rate (budget 10 %)",
        f"close() after a block: {r.close_s * 1e3:.0f} ms (draining the writer queue); file {r.bytes_per_s / 1e3:.0f} kB "
        f"per second of robot time, {r.images_per_s:.1f} images/s; loop waited for the writer {r.queue_waits} times",
    ])
