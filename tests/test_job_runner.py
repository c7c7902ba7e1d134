"""The local and the Ray backends run the same jobs to the same results and files."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.errors import ConfigError
from hmc_app.job_runner import Backend

ray = pytest.importorskip("ray", reason="Ray is not installed (it is in the test extra: pip install -e '.[test]')")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "slurm"}, "unknown backend 'slurm'"),
        ({"workers": 0}, "--workers must be at least 1"),
        ({"address": "auto"}, "--address names a Ray cluster"),
        ({"name": "ray", "address": " "}, "--address must not be empty"),
    ],
)
def test_a_bad_backend_is_a_one_line_error(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        Backend(**kwargs)


def _comparable(result) -> dict:
    """What an episode's result says, less where and how fast it ran."""
    fields = dict(vars(result))
    for k in ("wall", "path"):
        fields.pop(k)
    return fields


def test_demos_on_a_local_ray_instance_match_the_local_processes(tmp_path):
    from hmc_app.demos.demos import run_demos
    from hmc_app.record import read_episode

    runs = {}
    for name in ("local", "ray"):
        runs[name] = run_demos(
            "lift_bottle",
            "multi",
            "seen",
            2,
            out=tmp_path / name,
            seed=3,
            progress=False,
            backend=Backend(name, 2),
        )
    local, remote = runs["local"], runs["ray"]
    assert [r.seed for r in local] == [r.seed for r in remote] == [3, 4]
    assert [_comparable(r) for r in local] == [_comparable(r) for r in remote]
    assert any(r.success for r in local)  # real episodes, not empty ones
    for a, b in zip(local, remote):
        assert a.path is not None and b.path is not None and a.path != b.path
        ea, eb = read_episode(a.path), read_episode(b.path)
        assert len(ea.state) == len(eb.state) > 1000
        for name in ("q", "dq", "tau"):
            np.testing.assert_array_equal(ea.state[name], eb.state[name])
        np.testing.assert_array_equal(ea.motor["tau_ff"], eb.motor["tau_ff"])
        assert ea.result is not None and eb.result is not None  # both closed cleanly
        when = ("closed_utc", "queue_waits")  # when it was written, and how often the loop waited for the writer
        assert {k: v for k, v in ea.result.items() if k not in when} == {
            k: v for k, v in eb.result.items() if k not in when
        }
    assert not ray.is_initialized()  # the instance it started is shut down again


def test_evaluation_on_a_local_ray_instance_matches_the_local_processes():
    """Trials render the head camera for the policy: the Ray workers get the OpenGL back-end."""
    from pathlib import Path

    from hmc_app.policy.evaluate import Variant, evaluate

    model = Path(__file__).resolve().parent.parent / "models" / "hmc_lift_bottle"
    variant = Variant("hmc", str(model), None)
    rows = {
        name: evaluate(
            [variant], ["lift_bottle"], ["seen"], trials=2, max_seconds=1.0, progress=False, backend=Backend(name, 2)
        )
        for name in ("local", "ray")
    }
    for a, b in zip(rows["local"], rows["ray"]):
        a, b = dict(a), dict(b)
        assert a.pop("inference_ms") > 0 and b.pop("inference_ms") > 0
        assert a == b
    assert [r["seed"] for r in rows["ray"]] == [1000, 1001]
    assert all(r["duration"] >= 0.99 for r in rows["ray"])  # the trials ran their second
