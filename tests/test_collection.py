"""Collecting a dataset on the page: numbered episodes in a named folder, "Save and next"
with the next seed, outcomes from the task checker or the operator, counters and flags;
the recordings are real MCAP episodes a dataset builds from."""

import json

import numpy as np
import pytest

from hmc_app.teleop.collection import INDEX, MIN_EPISODE_SECONDS, EpisodeCollection
from hmc_app.teleop.engine import TeleopEngine
from hmc_app.teleop.recording import RecordingControl


def _collection(tmp_path, task="lift_bottle"):
    engine = TeleopEngine(task, realtime=False)
    rc = RecordingControl(engine, folder=tmp_path)
    col = EpisodeCollection(
        rc, lambda seed: engine.rebuild(seed=seed), inputs=lambda: engine.operator_inputs, driven=lambda: engine.driven
    )
    return engine, rc, col


def _nudge(engine, dz=0.01):
    """What a gizmo drag does: move the right hand target a little."""
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(1, pos[1] + np.array([0.0, 0.0, dz]), rot[1])


def test_ten_episodes_are_collected_with_no_name_but_the_datasets(tmp_path):
    from hmc_app.record import read_episode

    engine, rc, col = _collection(tmp_path)
    col.open("bottle demos")
    col.start()
    for i in range(10):
        _nudge(engine)
        engine.advance(0.3)
        row = col.save_and_next(record_next=i < 9)
        assert row["episode"] == f"episode_{i + 1:06d}.mcap" and row["seed"] == i
        assert engine.seed == i + 1  # the next scene
    assert not rc.recording
    folder = tmp_path / "bottle_demos"
    files = sorted(p.name for p in folder.glob("*.mcap"))
    assert files == [f"episode_{i:06d}.mcap" for i in range(1, 11)]
    rows = [json.loads(line) for line in (folder / INDEX).read_text().splitlines()]
    assert [r["seed"] for r in rows] == list(range(10))
    for r in rows:
        ep = read_episode(folder / r["episode"])
        assert ep.result is not None and ep.result["success"] is r["success"] is False  # 0.3 s lifts nothing
        assert r["outcome"] == "checker" and r["inputs"] == 1
        assert r["flags"] == [f"too short ({r['seconds']:.1f} s)"]
        assert r["seconds"] == pytest.approx(0.3, abs=0.01)
    t = col.totals()
    assert (t.episodes, t.successes, t.flagged) == (10, 0, 10) and t.seconds == pytest.approx(3.0, abs=0.05)
    assert "**10** episodes" in col.summary()


def test_the_operators_mark_overrides_the_checker_and_an_idle_episode_is_flagged(tmp_path):
    engine, rc, col = _collection(tmp_path)
    col.open("marks")
    col.start()
    engine.advance(MIN_EPISODE_SECONDS + 0.1)  # long enough, but nobody moved a hand
    rc.mark(True)
    row = col.save_and_next(record_next=True)
    assert row["success"] is True and row["outcome"] == "operator"
    assert row["flags"] == ["no operator input"]
    _nudge(engine)
    engine.advance(MIN_EPISODE_SECONDS + 0.1)
    row = col.save()
    assert row["flags"] == [] and row["outcome"] == "checker" and row["success"] is False


def test_a_continued_collection_never_reuses_an_episode_number(tmp_path):
    engine, rc, col = _collection(tmp_path)
    col.open("again")
    col.start()
    engine.advance(0.1)
    col.save()
    col.start()
    engine.advance(0.1)
    col.discard()  # episode 2 dropped, the scene reset
    again = EpisodeCollection(rc, lambda seed: engine.rebuild(seed=seed), inputs=lambda: 0, driven=lambda: False)
    again.open("again")  # as after a restart of the page
    assert again.next_number() == 2 and again.totals().episodes == 1
    assert again.start().name == "episode_000002.mcap"
    engine.advance(0.1)
    again.save()
    assert again.next_number() == 3


def test_a_dataset_name_cannot_leave_the_recordings_folder(tmp_path):
    _, _, col = _collection(tmp_path)
    folder = col.open("../../etc")
    assert folder.parent == tmp_path.resolve()
    with pytest.raises(RuntimeError, match="no episode"):
        col.save()


def test_a_script_driven_episode_is_not_flagged_for_missing_commands(tmp_path):
    engine, rc, col = _collection(tmp_path)
    col.open("scripted")
    col.start()
    engine.start_script("multi")
    engine.advance(MIN_EPISODE_SECONDS + 0.1)
    row = col.save()
    assert row["driven"] is True and row["flags"] == []


def test_the_record_tabs_recorder_line_follows_a_recording_the_collection_makes(tmp_path):
    """The Record tab shows the collection's dataset and the plain recorder together: the
    recorder's line must not say "Not recording" while the collection records."""
    from hmc_app.teleop.address import free_port
    from hmc_app.teleop.app import TeleopApp

    app = TeleopApp("lift_bottle", port=free_port(), recordings=str(tmp_path))
    try:
        d, col = app.dashboard, app.collection
        idle = f"Not recording. Files go to {tmp_path.name}/."
        assert d.rec_text.content == idle
        col.open("demos")
        col.start()
        d.update_status("", "")
        assert d.rec_text.content == "Recording to `demos/episode_000001.mcap`"
        app.engine.advance(0.2)
        col.discard()
        d.update_status("", "")
        assert d.rec_text.content == idle
    finally:
        app.stop()
