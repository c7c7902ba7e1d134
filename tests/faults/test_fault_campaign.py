"""The fault campaign, once each (`hmc bench faults --repeats N` for more): every fault is
injected into the real parts and the app's promise must hold: no non-finite, over-limit
or over-rate torque, damping within the watchdog's timeout, one-line errors that change
no file, no server moved silently to another port."""

import pytest

from hmc_app.bench.fault_campaign import AREAS, format_campaign, run_campaign
from hmc_app.bench.page_driver import browser_missing


@pytest.mark.parametrize("area", AREAS)
def test_every_fault_of_the_campaign_keeps_the_apps_promise(area):
    if area == "browser" and (why := browser_missing()):
        pytest.skip(why)
    results = run_campaign(repeats=1, areas=(area,))
    assert results and all(r.injections >= 1 for r in results)
    failed = [r for r in results if not r.ok]
    assert not failed, format_campaign(failed)


def test_the_campaign_injects_every_field_of_an_operator_command():
    from hmc_app.bench.fault_campaign import BAD_VALUES, _fields
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    hold = ControlSession(Simulation("lift_bottle")).hold_command()
    paths = list(_fields(hold))
    assert {p[0] for p in paths} == {"targets", "profiles", "weights", "whole_body"}
    assert {p[1] for p in paths if p[0] == "profiles"} == {
        "position",
        "joint_impedance",
        "cartesian_impedance",
        "hybrid",
    }
    results = run_campaign(repeats=1, areas=("control",))
    assert sum(r.injections for r in results if r.fault.startswith("NaN")) == len(paths) * len(BAD_VALUES)


def test_a_real_full_disk_stops_the_recording_and_keeps_its_chunks():
    """The page records into a size-limited filesystem until it is full (where this process
    may mount one): the recording stops saying so, the simulation runs on, the complete
    chunks read back."""
    from hmc_app.bench.recorder_faults import _disk_full_mounted, tmpfs_missing

    if why := tmpfs_missing():
        pytest.skip(why)
    result = _disk_full_mounted(1)
    assert result is not None and result.ok, format_campaign([result] if result else [])
    assert "disk is full" in result.outcome
