"""The soak, short (`hmc bench soak --minutes 60` is the long setting): the page served
with a real headless Chromium tab doing what operators do, its figures sampled."""

import numpy as np
import pytest

from hmc_app.bench.page_driver import browser_missing

if why := browser_missing():
    pytest.skip(why, allow_module_level=True)


def test_a_short_soak_drives_the_page_without_growing_memory_or_stopping_the_loop():
    from hmc_app.bench.soak import MEMORY_GROWTH, format_soak, run_soak

    r = run_soak(seconds=120.0, sample_every=4.0, baseline=20.0, reload_every=2)
    text = format_soak(r)
    print(text)
    assert not r.problems, text
    # every kind of action was done at least once, in the real page
    for kind in ("gizmo drags", "mode changes", "episodes saved", "reconnects"):
        assert r.actions.get(kind, 0) >= 1, text
    assert r.warm is not None and len([s for s in r.samples if s.t >= r.start]) >= 4, text
    assert r.memory_growth <= MEMORY_GROWTH, text
    # the loop ran the whole time: every interval stepped the simulation, those with a scene
    # reset too (they count the old runner's ticks and the new one's), and each reset
    # stopped it only while the next scene was built
    assert all(s.sim_hz > 100 for s in r.samples), text
    assert r.pauses and max(r.pauses) < 1.5, text
    assert r.ticks > 100 * r.seconds, text
    # what each tick spent waiting (not on the loop thread's CPU) is part of its compute time
    for x in r.samples:
        assert np.isfinite(x.wait_p99_ms) and 0.0 <= x.wait_p99_ms <= x.tick_p99_ms + 1e-9, text
    # every tick went into the soak's histogram, and its 99th percentile lies between the
    # best and the worst interval's (a quantile of a mixture lies between its parts')
    assert r.tick_histogram.sum() == r.ticks, text
    p99s = [x.tick_p99_ms for x in r.samples]
    assert min(p99s) - 0.011 <= r.tick_p99_all_ms <= max(p99s) + 0.011, text


def test_the_soaks_tick_percentile_counts_every_tick_to_ten_microseconds():
    from hmc_app.bench.soak import SoakReport

    r = SoakReport(seconds=1.0, baseline=0.0)
    assert np.isnan(r.tick_p99_all_ms)
    r.count_ticks([0.000425] * 985)
    r.count_ticks([0.003105] * 15 + [0.5])  # 1.5 % slow, one beyond the histogram's range
    assert r.tick_histogram.sum() == 1001 and r.tick_histogram[-1] == 1
    assert r.tick_p99_all_ms == pytest.approx(3.11)  # the slow ticks' bin, [3.10, 3.11) ms
    r.count_ticks([0.000425] * 1000)
    assert r.tick_p99_all_ms == pytest.approx(0.43)
