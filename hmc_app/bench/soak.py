"""`hmc bench soak`: the page served for a long time, a headless Chromium tab driving it.

The app serves the page (real time, its own threads) and one Chromium tab
(`hmc_app.headless`, Playwright, its client in a child process: `remote_page`, so the app's
interpreter is not the one decoding the tab's traffic) does what operators do, in a cycle: drag a hand gizmo
with the mouse (found on screen, `hmc_app.bench.page_driver`), press a mode button, start
a recording and save it a few seconds later, and now and then reload the page (a
reconnect). Every `sample_every` seconds a sample is taken of this process's resident
memory, the simulation's rate, the 99th percentile of the loop's tick compute time since
the last sample (and every tick's compute time goes into one histogram of the whole soak,
`TICK_BIN` wide, which holds no more memory after an hour than after a minute), the late ticks (begun more than one 2 ms period behind the wall clock)
and the re-anchors after a stall (`SimRunner`).

The promises checked (`SoakReport.ok`): the resident memory grows by at most
`MEMORY_GROWTH` over its value at `baseline` seconds (default: the first minute); the
99th percentile of all the soak's ticks (`SoakReport.tick_p99_all_ms`) stays within the
2 ms budget; the loop never stopped (every interval ran ticks) and no
operator-tick or render error was left standing. A loaded machine (the browser on the same
cores) shows up as late ticks, not as a broken promise: the table says how many.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from hmc_app.teleop.address import free_port
from hmc_app.teleop.runner import tick_wait

__all__ = ["SoakSample", "SoakReport", "run_soak", "format_soak", "MEMORY_GROWTH", "TICK_BUDGET", "TICK_BIN"]

#: Largest allowed growth of resident memory after the baseline (10 %).
MEMORY_GROWTH = 0.10
#: The loop's tick budget [s] (one 500 Hz control period).
TICK_BUDGET = 0.002
#: Width [s] of the bins of the soak's histogram of tick compute times (10 us); the last of
#: `_TICK_BINS` bins holds every tick from 20 ms up.
TICK_BIN = 1e-5
_TICK_BINS = 2001
_MODES = ("Cartesian impedance", "Joint impedance", "Hybrid force-position", "Position")


@dataclass(frozen=True)
class SoakSample:
    """t [s] since the start; rss_mb [MiB]; sim_hz [Hz] over the interval; tick_p99_ms [ms]
    of the interval's ticks; late, reanchors: counts in the interval; clients: tabs
    connected; wait_p99_ms [ms] of the part of each tick not spent on the loop's CPU."""

    t: float
    rss_mb: float
    sim_hz: float
    tick_p99_ms: float
    late: int
    reanchors: int
    clients: int
    reset: bool = False  # the scene was reset in the interval (its rate includes the reset's pause)
    #: [ms] 99th percentile of the interval's tick waits: a tick's compute time less the loop
    #: thread's CPU time in it (waiting for a core, or for the interpreter lock)
    wait_p99_ms: float = float("nan")


@dataclass
class SoakReport:
    """The samples, the operator actions done (counts by kind), the baseline [s], what went
    wrong (one line each) and the verdict."""

    seconds: float
    baseline: float
    samples: list[SoakSample] = field(default_factory=list)
    actions: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    ticks: int = 0
    action_seconds: dict[str, float] = field(default_factory=dict)
    warm: float | None = None  # [s] when every kind of action had been done once
    missed: list[str] = field(default_factory=list)  # actions the page was too slow for (what and when)
    priorities: list[str] = field(default_factory=list)  # the loop thread's scheduling, each one seen
    pauses: list[float] = field(default_factory=list)  # [s] each scene reset's stop of the loop
    #: Every tick's compute time, counted in bins `TICK_BIN` wide (bin k: [k, k + 1) bins).
    tick_histogram: np.ndarray = field(default_factory=lambda: np.zeros(_TICK_BINS, dtype=np.int64))

    def count_ticks(self, seconds) -> None:
        """Add tick compute times [s] to `tick_histogram`."""
        k = np.minimum(np.asarray(seconds, dtype=float) / TICK_BIN, _TICK_BINS - 1).astype(np.int64)
        self.tick_histogram += np.bincount(k, minlength=_TICK_BINS)

    @property
    def tick_p99_all_ms(self) -> float:
        """The 99th percentile [ms] of every tick of the soak: the upper edge of the
        histogram bin in which 99 % of the ticks are reached (exact to one `TICK_BIN`, never
        an underestimate); NaN without ticks."""
        counts = np.cumsum(self.tick_histogram)
        if counts[-1] == 0:
            return float("nan")
        k = int(np.searchsorted(counts, 0.99 * counts[-1]))
        return 1e3 * TICK_BIN * (k + 1)

    @property
    def start(self) -> float:
        """[s] from where memory growth is measured: the baseline, or when every action
        had been done once if that is later (first uses allocate once: the head camera's
        renderer when recording starts, a reconnecting tab's scene)."""
        return max(self.baseline, self.warm or 0.0)

    def memory_quarters(self) -> tuple[float, float] | None:
        """Resident memory [MiB] after `start`: the median of the first quarter of the
        samples and of the last (medians: a scene reset or a recording's start allocates for
        a moment, which is not growth); None with fewer than four samples."""
        after = [s.rss_mb for s in self.samples if s.t >= self.start]
        if len(after) < 4:
            return None
        q = len(after) // 4
        return float(np.median(after[:q])), float(np.median(after[-q:]))

    @property
    def memory_growth(self) -> float:
        """Last quarter over first quarter (`memory_quarters`), minus 1."""
        quarters = self.memory_quarters()
        return float("nan") if quarters is None else quarters[1] / quarters[0] - 1.0

    @property
    def tick_p99_ms(self) -> float:
        """The worst sample's tick p99 [ms] (a figure reported beside the promise, which is
        `tick_p99_all_ms`) (a sample without ticks has none: it counts as
        a stalled loop in `stalled`)."""
        return max((s.tick_p99_ms for s in self.samples if np.isfinite(s.tick_p99_ms)), default=float("nan"))

    @property
    def stalled(self) -> int:
        """Samples in which the loop ran no tick at all."""
        return sum(1 for s in self.samples if s.sim_hz == 0)

    @property
    def ok(self) -> bool:
        growth = self.memory_growth
        return (
            not self.problems
            and np.isfinite(growth)
            and growth <= MEMORY_GROWTH
            and self.tick_p99_all_ms <= 1e3 * TICK_BUDGET
            and self.stalled == 0
        )


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _sampler(app, report: SoakReport, stop: threading.Event, every: float, t0: float) -> None:
    """Every `every` seconds, one `SoakSample` over the interval's ticks. A scene reset
    replaces the `SimRunner` (`engine.on_rebuild`): an interval with resets counts the
    ticks of every runner that ran in it (the old one's up to its stop, the new ones' from
    their start), so its rate includes the reset's pause, which is also kept on its own
    (`SoakReport.pauses`: the new runner's first tick after the old one's last)."""
    engine = app.engine
    fresh: list = []  # runners started since the last sample, in order (on_rebuild's thread)
    engine.on_rebuild.append(lambda: fresh.append(engine.runner))
    runner = engine.runner
    ticks0, late0, re0, last_wall = runner.ticks_run, runner.late_ticks, runner.reanchors, time.perf_counter()
    while not stop.wait(every):
        now = time.perf_counter()
        started, fresh[:] = list(fresh), []
        n = runner.ticks_run - ticks0
        ticks = runner.recent_ticks(n)
        late, reanchors = runner.late_ticks - late0, runner.reanchors - re0
        previous = runner
        for new in started:
            if new is previous:
                continue
            if new.first_tick_at is not None and previous.last_tick_at is not None:
                report.pauses.append(new.first_tick_at - previous.last_tick_at)
            n += new.ticks_run
            ticks += new.recent_ticks(new.ticks_run)
            late, reanchors = late + new.late_ticks, reanchors + new.reanchors
            previous = new
        reset = previous is not runner
        times = [wall for wall, _ in ticks]
        waits = [tick_wait(wall, cpu) for wall, cpu in ticks]
        runner = previous
        report.samples.append(
            SoakSample(
                now - t0,
                _rss_mb(),
                n / (now - last_wall),
                1e3 * float(np.percentile(times, 99)) if times else float("nan"),
                late,
                reanchors,
                len(app.server.get_clients()),
                reset,
                1e3 * float(np.percentile(waits, 99)) if waits else float("nan"),
            )
        )
        report.ticks += n
        report.count_ticks(times)
        if runner.priority_status not in (*report.priorities, "not started"):
            report.priorities.append(runner.priority_status)
        ticks0, late0, re0, last_wall = runner.ticks_run, runner.late_ticks, runner.reanchors, now


def run_soak(
    *,
    seconds: float = 3600.0,
    task: str = "lift_bottle",
    sample_every: float = 5.0,
    baseline: float = 60.0,
    reload_every: int = 5,
) -> SoakReport:
    """Serve the page for `seconds` with a Chromium tab driving it (see the module's text).
    Raises `ConfigError` when Chromium or Playwright is missing."""
    from hmc_app.bench.page_driver import (
        BROWSER_NICE,
        TAB_VIEWPORT,
        drag_hand_arrow,
        open_tab,
        sync_playwright_for,
        tab_client,
        wait_for,
    )
    from hmc_app.bench.remote_page import RemotePage
    from hmc_app.teleop.app import TeleopApp

    sync_playwright_for("the soak")  # a one-line error when Chromium or Playwright is missing
    report = SoakReport(float(seconds), min(float(baseline), float(seconds) / 3))
    actions = report.actions
    with tempfile.TemporaryDirectory() as tmp:
        app = TeleopApp(task, port=free_port(), recordings=tmp)
        app.start()
        stop = threading.Event()
        t0 = time.perf_counter()
        sampler = threading.Thread(target=_sampler, args=(app, report, stop, sample_every, t0), daemon=True)
        sampler.start()
        try:
            with RemotePage(tmp, viewport=TAB_VIEWPORT, nice=BROWSER_NICE) as page:
                client = open_tab(app, page)
                cycle = 0

                def act(kind: str, fn) -> bool:
                    """Do one operator action; count it and its time [s]. False if it failed."""
                    t = time.perf_counter()
                    try:
                        fn()
                    except AssertionError as exc:  # the page was too slow for a wait, or a press missed
                        actions[f"{kind} (missed)"] = actions.get(f"{kind} (missed)", 0) + 1
                        report.missed.append(f"{kind} at {time.perf_counter() - t0:.0f} s: {exc}")
                        return False
                    except Exception as exc:  # the page did not answer (a Playwright timeout)
                        actions[f"{kind} (failed)"] = actions.get(f"{kind} (failed)", 0) + 1
                        report.problems.append(f"{kind}: {str(exc).splitlines()[0][:120]}")
                        return False
                    finally:
                        report.action_seconds[kind] = report.action_seconds.get(kind, 0.0) + time.perf_counter() - t
                    actions[kind] = actions.get(kind, 0) + 1
                    return True

                def record() -> None:
                    """The Record tab's collection flow: record an episode, "Save and next"
                    (saved; the scene resets and the next starts), then discard that one."""
                    page.get_by_role("tab", name="Record", exact=True).press("Enter", timeout=30_000)
                    if not app.dashboard.col_name.value:
                        name = page.locator(
                            "xpath=//label[normalize-space()='Dataset name']/following::*[self::input or self::textarea][1]"
                        )
                        name.fill("soak")
                        name.press("Enter")
                        assert wait_for(lambda: app.dashboard.col_name.value == "soak", 30), "the name was not taken"
                    rows = len(app.collection.rows())
                    page.get_by_role("button", name="Record episode").dispatch_event("click", timeout=30_000)
                    assert wait_for(lambda: app.collection.recording_episode, 30), "no episode started in 30 s"
                    time.sleep(2.0)
                    page.get_by_role("button", name="Save and next").dispatch_event("click", timeout=30_000)
                    saved = lambda: len(app.collection.rows()) == rows + 1 and app.collection.recording_episode  # noqa: E731
                    assert wait_for(saved, 60), "the episode was not saved in 60 s"
                    page.get_by_role("button", name="Discard and reset").dispatch_event("click", timeout=30_000)
                    assert wait_for(lambda: not app.recording.recording, 30), "the recording did not stop in 30 s"
                    page.get_by_role("tab", name="Mode", exact=True).press("Enter", timeout=30_000)

                def reload() -> None:
                    nonlocal client
                    known = set(app.server.get_clients())
                    page.reload(wait_until="domcontentloaded", timeout=60_000)
                    page.wait_for_selector("canvas", timeout=60_000)
                    client = tab_client(app, known=known, timeout=60)

                while time.perf_counter() - t0 < seconds:
                    cycle += 1
                    act("gizmo drags", lambda h=cycle % 2: drag_hand_arrow(app, page, client=client, hand=h))
                    mode = _MODES[cycle % len(_MODES)]
                    act(
                        "mode changes",
                        lambda m=mode: page.get_by_role("button", name=m, exact=True).dispatch_event(
                            "click", timeout=30_000
                        ),
                    )
                    act("episodes saved", record)
                    if reload_every and cycle % reload_every == 0:
                        act("reconnects", reload)
                    if report.warm is None:  # every action done once: what is allocated once is
                        report.warm = time.perf_counter() - t0
                    time.sleep(1.0)
        finally:
            stop.set()
            sampler.join(timeout=2 * sample_every)
            e = app.engine
            if e.runner.error is not None:
                report.problems.append(f"the simulation loop stopped: {e.runner.error}")
            elif not e.runner.running:
                report.problems.append("the simulation loop is not running")
            if e.last_error and e.last_error.startswith(("operator tick", "render")):
                report.problems.append(e.last_error)
            app.stop()
    return report


def _memory_text(r: SoakReport) -> str:
    quarters = r.memory_quarters()
    return "too few samples" if quarters is None else f"{quarters[0]:.0f} -> {quarters[1]:.0f} MiB"


def _worst(values: list[float]) -> float:
    return max(values, default=float("nan"))


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def format_soak(r: SoakReport) -> str:
    """The soak's figures as Markdown: the summary line and a table of samples (every one
    for a short soak, about 20 spread over a long one)."""
    s = r.samples
    growth = r.memory_growth
    late = sum(x.late for x in s)
    steady = [x.tick_p99_ms for x in s if not x.reset and np.isfinite(x.tick_p99_ms)]
    waits = [x.wait_p99_ms for x in s if not x.reset and np.isfinite(x.wait_p99_ms)]
    lines = [
        f"Soak: {r.seconds / 60:.1f} min, {', '.join(f'{v} {k}' for k, v in r.actions.items()) or 'no actions'}.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| resident memory from {r.start:.0f} s (first quarter -> last quarter, medians) | "
        + _memory_text(r)
        + f" (growth {100 * growth:+.1f} %, limit {100 * MEMORY_GROWTH:.0f} %) |",
        f"| simulation rate, median (lowest sample without a scene reset) | {np.median([x.sim_hz for x in s]):.0f} Hz "
        f"({min((x.sim_hz for x in s if not x.reset), default=float('nan')):.0f} Hz) |"
        if s
        else "| simulation rate | - |",
        f"| loop tick compute time, 99th percentile of every tick | {r.tick_p99_all_ms:.2f} ms "
        f"(budget {1e3 * TICK_BUDGET:.0f} ms) |",
        f"| the same, per sample: worst | {r.tick_p99_ms:.2f} ms |",
        f"| the same, samples without a scene reset: worst, median | {_worst(steady):.2f} ms, "
        f"{_median(steady):.2f} ms |",
        f"| the same, the part spent waiting (compute time less the loop thread's CPU time): median, worst | "
        f"{_median(waits):.2f} ms, {_worst(waits):.2f} ms |",
        f"| samples over the budget | {sum(1 for x in s if np.isfinite(x.tick_p99_ms) and x.tick_p99_ms > 1e3 * TICK_BUDGET)} "
        f"of {len(s)} |",
        f"| late ticks (begun > 2 ms behind the wall clock) | {late} of {r.ticks} ({100 * late / max(1, r.ticks):.2f} %) |",
        f"| re-anchors after a stall (> 0.1 s behind) | {sum(x.reanchors for x in s)} |",
        f"| scene resets: the loop stopped while the next scene was built (median, worst) | {len(r.pauses)}"
        + (f": {1e3 * np.median(r.pauses):.0f} ms, {1e3 * max(r.pauses):.0f} ms |" if r.pauses else " |"),
        f"| the loop thread's scheduling | {'; '.join(r.priorities) or '-'} |",
        f"| intervals without a tick | {r.stalled} of {len(s)} |",
        "| time per action (mean) | "
        + ", ".join(f"{k} {v / max(1, r.actions.get(k, 0)):.1f} s" for k, v in r.action_seconds.items())
        + " |",
        f"| problems | {'; '.join(r.problems) or 'none'} |",
        f"| promises held | {'yes' if r.ok else '**no**'} |",
    ]
    if s:
        step = max(1, len(s) // 20)
        lines += [
            "",
            "| t [s] | RSS [MiB] | sim [Hz] | tick p99 [ms] | of it waiting, p99 [ms] | late | re-anchors | tabs |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for x in s[::step]:
            lines.append(
                f"| {x.t:.0f} | {x.rss_mb:.0f} | {x.sim_hz:.0f}{' (reset)' if x.reset else ''} | {x.tick_p99_ms:.2f} | "
                f"{x.wait_p99_ms:.2f} | {x.late} | {x.reanchors} | {x.clients} |"
            )
    return "\n".join(lines)
