"""`hmc bench record`: what recording costs the 500 Hz loop.

A `ControlSession` runs one scene with a fresh `OperatorCommand` streamed every
`command_every` ticks (as the teleop page or a scripted expert would) and the head camera
rendered every `camera_every` ticks whether or not a recorder listens (rendering is the
session's cost, not the recorder's). One `EpisodeRecorder` records throughout; it is
attached to the session for the "with" blocks and detached for the "without" blocks.

Two measurements:

* Flat out: `repeats` pairs of short blocks (`seconds` of robot time each, "without" then
  "with"), the loop stepping as fast as it can. Pairs are short and interleaved because
  this machine's speed drifts by tens of % within seconds; the overhead is the median over
  pairs of ``1 - rate_with / rate_without``, and ``in_loop_us`` the median extra wall time
  per tick. Running flat out (about 10 x real time here) asks the writer process to encode
  ten seconds of recording per second, on the cores the loop uses.
* Real time: `realtime_seconds` of ticks paced at the control rate (sleeping to each tick's
  deadline, as the teleop runner does), alternating without and with the recorder in
  half-second blocks. ``busy`` is the time a tick takes from its start to the end of its
  work; the real-time overhead is the recorder's extra busy time as % of the control period
  (what it takes from the loop's time budget), and ``late`` counts ticks whose work ran past
  their period.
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
    """Flat out: rates in control ticks per second (medians over the blocks), overhead in %
    (median over pairs), in_loop_us: extra wall time per tick [us] (median over pairs).
    Real time: busy_*_us: mean work time per tick [us]; realtime_overhead_percent: the
    recorder's extra busy time as % of the control period; late_*: ticks whose work
    overran the period. close_s: time close() took; bytes_per_s: file size per second of
    robot time; queue_waits: times the loop had to wait for the writer."""

    task: str
    seconds: float
    repeats: int
    camera_every: int
    command_every: int
    ticks_per_s_without: float
    ticks_per_s_with: float
    overhead_percent: float
    in_loop_us: float
    realtime_seconds: float
    period_us: float
    busy_without_us: float
    busy_with_us: float
    realtime_overhead_percent: float
    late_without: int
    late_with: int
    close_s: float
    bytes_per_s: float
    images_per_s: float
    queue_waits: int


def bench_record(
    task: str = "lift_bottle",
    *,
    seconds: float = 0.5,
    repeats: int = 15,
    camera_every: int = 25,
    command_every: int = 10,
    realtime_seconds: float = 4.0,
    folder: str | Path | None = None,
) -> RecordBenchResult:
    from hmc_app.errors import ConfigError
    from hmc_app.record.episode_meta import EpisodeMeta
    from hmc_app.record.episode_recorder import EpisodeRecorder
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    if seconds <= 0 or repeats < 1 or camera_every < 0 or command_every < 1 or realtime_seconds < 0:
        raise ConfigError(
            "hmc bench record: --seconds must be > 0, --repeats >= 1, --camera-every >= 0, "
            "--command-every >= 1, --realtime-seconds >= 0"
        )
    if camera_every:
        os.environ.setdefault("MUJOCO_GL", "egl")
    session = ControlSession(Simulation(task), camera_every=camera_every)
    base = session.hold_command()
    dt = session.sim.control_dt
    ticks = max(1, int(round(seconds / dt)))
    meta = EpisodeMeta.from_session(session, source="other", notes="hmc bench record")
    counter = [0]

    def tick() -> None:
        if counter[0] % command_every == 0:
            session.command(dataclasses.replace(base))
        counter[0] += 1
        session.step()

    def flat_out() -> float:
        t0 = time.perf_counter()
        for _ in range(ticks):
            tick()
        return ticks / (time.perf_counter() - t0)

    def paced(n: int) -> tuple[float, int]:
        """Run n ticks at the control rate; (summed busy time [s], ticks that overran)."""
        busy, late = 0.0, 0
        deadline = time.perf_counter()
        for _ in range(n):
            t0 = time.perf_counter()
            tick()
            t1 = time.perf_counter()
            busy += t1 - t0
            late += (t1 - t0) > dt
            deadline = max(deadline + dt, t1 - dt)  # after an overrun, do not try to catch up
            if deadline > t1:
                time.sleep(deadline - t1)
        return busy, late

    flat_out()  # warm-up: renderer, caches
    without, with_, pair_overheads, pair_extra = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="hmc-bench-record-", dir=folder) as tmp:
        rec = EpisodeRecorder(Path(tmp) / "bench.mcap", meta=meta)
        t_recorded = 0.0

        def recording(on: bool) -> None:
            if on:
                rec.attach(session)
            else:
                rec.detach()
                _drain(rec)

        for _ in range(repeats):
            a = flat_out()
            recording(True)
            b = flat_out()
            recording(False)
            t_recorded += ticks * dt
            without.append(a)
            with_.append(b)
            pair_overheads.append(100.0 * (1.0 - b / a))
            pair_extra.append(1e6 * (1.0 / b - 1.0 / a))
        rt_blocks = int(realtime_seconds / 0.5)
        rt_ticks = max(1, int(round(0.5 / dt)))
        busy = {False: 0.0, True: 0.0}
        late = {False: 0, True: 0}
        for k in range(2 * rt_blocks):
            on = bool(k % 2)
            if on:
                recording(True)
            b_, l_ = paced(rt_ticks)
            if on:
                recording(False)
                t_recorded += rt_ticks * dt
            busy[on] += b_
            late[on] += l_
        n_rt = max(1, rt_blocks * rt_ticks)
        t0 = time.perf_counter()
        path = rec.close()
        close_s = time.perf_counter() - t0
        size = path.stat().st_size
    a, b = statistics.median(without), statistics.median(with_)
    busy_without, busy_with = 1e6 * busy[False] / n_rt, 1e6 * busy[True] / n_rt
    rt_overhead = 100.0 * (busy_with - busy_without) / (1e6 * dt) if rt_blocks else float("nan")
    return RecordBenchResult(
        task,
        seconds,
        repeats,
        camera_every,
        command_every,
        a,
        b,
        statistics.median(pair_overheads),
        statistics.median(pair_extra),
        rt_blocks * 0.5,
        1e6 * dt,
        busy_without,
        busy_with,
        rt_overhead,
        late[False],
        late[True],
        close_s,
        size / t_recorded,
        rec.images / t_recorded,
        rec.queue_waits,
    )


def _drain(rec, timeout: float = 30.0) -> None:
    """Wait (bounded) until the recorder's queue to its writer is empty, so the writer's
    backlog from a "with" block does not run during the next "without" block."""
    end = time.monotonic() + timeout
    while rec.backlog and time.monotonic() < end:
        time.sleep(0.005)
    time.sleep(0.05)


def format_record_bench(r: RecordBenchResult) -> str:
    cam = f"head camera every {r.camera_every} ticks" if r.camera_every else "no camera"
    lines = [
        f"hmc bench record: {r.task}, {cam}, a new command every {r.command_every} ticks",
        f"flat out ({r.repeats} interleaved pairs of {r.seconds:g} s blocks):",
        "| | control ticks/s | real-time factor |",
        "|---|---|---|",
        f"| without recorder | {r.ticks_per_s_without:.0f} | {r.ticks_per_s_without * r.period_us / 1e6:.2f} |",
        f"| with recorder | {r.ticks_per_s_with:.0f} | {r.ticks_per_s_with * r.period_us / 1e6:.2f} |",
        f"overhead: {r.overhead_percent:+.1f} % of the loop rate (median over pairs; {r.in_loop_us:+.1f} us per tick)",
    ]
    if r.realtime_seconds > 0:
        lines += [
            f"real time ({r.realtime_seconds:g} s each way, paced at {1e6 / r.period_us:.0f} Hz):",
            f"busy per tick: {r.busy_without_us:.0f} us without, {r.busy_with_us:.0f} us with the recorder; "
            f"overhead {r.realtime_overhead_percent:+.1f} % of the {r.period_us:.0f} us period (budget 10 %); "
            f"ticks over the period: {r.late_without} without, {r.late_with} with",
        ]
    lines.append(
        f"close(): {r.close_s * 1e3:.0f} ms; file {r.bytes_per_s / 1e3:.0f} kB per second of robot time, "
        f"{r.images_per_s:.1f} images/s; loop waited for the writer {r.queue_waits} times"
    )
    return "\n".join(lines)
