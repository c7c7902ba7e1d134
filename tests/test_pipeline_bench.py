"""`hmc bench pipeline` on a tiny episode: every part of the loop is timed where it runs."""

from hmc_app.bench.pipeline_bench import STAGES, bench_pipeline, format_pipeline_bench


def test_the_pipeline_bench_times_every_part_of_a_recorded_episode():
    (row,) = bench_pipeline(["lift_bottle"], max_time=0.3)
    assert row.ticks == 150  # 0.3 s at 500 Hz
    assert set(row.stage_us) == set(STAGES)
    # each part was timed where the loop runs it (a part the loop no longer reaches through
    # the timed call would read zero here)
    for stage in STAGES:
        assert row.stage_us[stage] > 0.0, stage
    # exclusive times: the physics is not counted again in the simulator's other parts
    assert row.session_tick_us < sum(row.stage_us.values())
    assert row.stage_us["head camera"] > row.stage_us["robot read"]  # a render costs more than the state's copies
    assert row.rtf > row.rtf_camera > 0.0
    assert row.mb_per_second > 0.0 and row.read_s_per_second > 0.0
    assert row.mb_per_second_camera > row.mb_per_second  # the images are in the camera run's file
    assert row.build_s > 0.0 and row.rtf_camera_process > 0.0
    text = format_pipeline_bench([row])
    for stage in STAGES:
        assert f"| {stage} |" in text
    assert "session tick" in text and "real-time factor" in text and "episodes per second" in text
