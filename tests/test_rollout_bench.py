"""`hmc bench rollout` on a short trial of a shipped model."""

from pathlib import Path

import pytest

from hmc_app.policy.rollout_bench import bench_rollouts, format_rollout_bench, shipped_models

MODELS = Path(__file__).resolve().parent.parent / "models"


def test_the_shipped_models_are_found_with_their_tasks():
    found = {p.name: t for t, p in shipped_models()}
    assert found == {
        "hmc_lift_bottle": "lift_bottle",
        "hmc_open_drawer": "open_drawer",
        "hmc_scratch_wipe_table": "wipe_table",
    }


def test_a_short_trial_reports_its_time_and_the_networks_calls():
    (row,) = bench_rollouts([("lift_bottle", MODELS / "hmc_lift_bottle")], max_seconds=1.0)
    assert row.task == "lift_bottle" and row.model == "hmc_lift_bottle"
    assert row.duration == pytest.approx(1.0, abs=0.01)
    # 25 actions in a second, a chunk predicted every `execute` of them: the network ran
    assert 2 <= row.predictions <= 25 and 0 < row.predict_s < row.wall
    assert row.trials_per_minute == pytest.approx(60 / row.wall)
    assert "| hmc_lift_bottle | lift_bottle | 1000 |" in format_rollout_bench([row])


def test_a_model_without_a_task_is_a_one_line_error(capsys):
    from hmc_app.cli import main

    assert main(["bench", "rollout", "--models", str(MODELS / "hmc_lift_bottle")]) != 0
    err = capsys.readouterr().err
    assert "--models takes TASK=CKPT" in err and "Traceback" not in err
