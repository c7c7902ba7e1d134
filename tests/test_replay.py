"""`hmc replay`: recorded episodes posed from their own ``/truth/scene``, checked against the
simulator's poses while the episode ran; the curation file the page writes and the dataset
build honours; and the page in real headless Chromium, where the timeline moves the robot."""

from __future__ import annotations

import io
import json
import os
import time

import numpy as np
import pytest

from hmc_app.demos.demos import run_episode
from hmc_app.errors import DatasetError
from hmc_app.record import read_episode
from hmc_app.record.curation import CURATION_FILE, discarded, mark, verdict
from hmc_app.record.episode_meta import RecordingError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.session import SCENE_EVERY
from hmc_app.teleop.address import free_port

SECONDS = 2.0


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two recorded bottle episodes (the first cut at SECONDS) and, for the first, the
    simulator's whole qpos at every SCENE_EVERY-th tick, taken by a listener while it ran."""
    folder = tmp_path_factory.mktemp("replay")
    truth: dict[float, np.ndarray] = {}
    holder = {}

    def listener(rec) -> None:
        if rec.scene_qpos is not None:
            truth[round(float(rec.state.time), 6)] = rec.scene_qpos.copy()

    run_episode(
        "lift_bottle",
        "multi",
        seed=0,
        out=folder,
        max_time=SECONDS,
        listener=listener,
        on_session=lambda s: holder.__setitem__("session", s),
    )
    run_episode("lift_bottle", "multi", seed=1, out=folder, max_time=1.0)
    files = sorted(folder.glob("*.mcap"))
    return folder, files, truth, holder["session"].sim


def test_the_recording_holds_the_scene_state_the_simulator_had(recorded):
    _, files, truth, sim = recorded
    ep = read_episode(files[0])
    assert len(ep.scene) == len(truth) == int(round(SECONDS / sim.control_dt / SCENE_EVERY))
    assert ep.scene.qpos.shape[1] == sim.model.nq
    for t, qpos in zip(ep.scene.time, ep.scene.qpos):
        np.testing.assert_array_equal(qpos, truth[round(float(t), 6)])
    assert np.ptp(ep.scene.qpos[:, 7:], axis=0).max() > 0.1  # the arms moved


def test_the_replay_poses_the_scene_where_the_simulator_had_it(recorded):
    """Seeking the page's timeline poses every body as the simulator had it at that time
    (forward kinematics of the recorded qpos against the live simulator's xpos, which the
    episode's scene reproduces): the wrist and the bottle, at the start and later."""
    import mujoco

    from hmc_app.teleop.replay import ReplayPage, replay_files

    folder, files, truth, sim = recorded
    page = ReplayPage(replay_files([folder]), port=free_port())
    try:
        assert "lift_bottle (seen, seed 0)" in page.info.content and "failure" in page.info.content
        assert "lift_bottle seed 0" in page._labels[0] and page._labels[0].endswith("failure")
        view = page._view
        assert view is not None
        model, data = sim.model, mujoco.MjData(sim.model)
        wrist, bottle = model.body("right_wrist_yaw_link").id, model.body("bottle").id
        moved = []
        times = read_episode(files[0]).scene.time
        for t in times[[0, len(times) // 2, -1]]:
            page.seek(float(t))
            data.qpos[:] = truth[round(float(t), 6)]
            mujoco.mj_kinematics(model, data)
            for b in (wrist, bottle):
                np.testing.assert_allclose(view.frames[b].position, data.xpos[b], atol=1e-9)
                np.testing.assert_allclose(view.frames[b].wxyz, data.xquat[b], atol=1e-9)
            moved.append(np.array(view.frames[wrist].position))
        assert np.linalg.norm(moved[2] - moved[0]) > 0.02  # the hand reached toward the bottle
        assert "phase" in page.now.content
        # the torque plot ends at the cursor with the recorded applied torque
        ep = read_episode(files[0])
        k = int(np.searchsorted(ep.time, float(times[-1]), side="right")) - 1
        elbow = UPPER_BODY_JOINTS.index("right_elbow_joint")
        plotted = page.plots["torque"].data
        assert plotted[0][-1] == ep.time[k] and plotted[4][-1] == ep.state.tau[k, elbow]
        page.episode_list.value = page._label(1)
        assert "seed 1" in page.info.content
    finally:
        page.stop()


def test_a_folder_past_the_summary_limit_opens_with_names_and_fills_its_lines_in(recorded):
    """A folder larger than the page lists at once opens with the file names; a thread then
    fills in each episode's task, seed and outcome, and the episode on show stays shown."""
    from hmc_app.teleop.replay import ReplayPage, replay_files

    folder, files, _, _ = recorded
    page = ReplayPage(replay_files([folder]), port=free_port(), summary_limit=1)
    try:
        assert page.summaries_done.wait(60), "the episode lines were not filled in"
        assert "lift_bottle seed 0" in page._labels[0] and "lift_bottle seed 1" in page._labels[1]
        assert tuple(page.episode_list.options) == tuple(page._labels)
        assert page.episode_list.value == page._labels[0] and page._shown == 0
        page.episode_list.value = page._labels[1]
        assert "seed 1" in page.info.content
    finally:
        page.stop()


def test_a_discarded_episode_is_left_out_of_the_dataset_built_from_its_folder(recorded, tmp_path):
    from hmc_app.dataset import build_dataset
    from hmc_app.dataset.dataset import load_dataset

    folder, files, _, _ = recorded
    assert verdict(files[0]) is None
    mark(files[0], keep=False)
    mark(files[1], keep=True)
    try:
        assert verdict(files[0]) is False and verdict(files[1]) is True
        assert discarded(folder) == {files[0].name}
        lines: list[str] = []
        out = build_dataset([folder], tmp_path / "ds", log=lines.append)
        episodes = load_dataset(out).meta["episodes"]
        assert [e["file"].split("/")[-1] for e in episodes] == [files[1].name]
        assert any("left out 1 recording(s) marked discarded" in line for line in lines)
        # a file named on its own is taken as given
        out2 = build_dataset([files[0]], tmp_path / "ds2")
        assert len(load_dataset(out2).meta["episodes"]) == 1
        mark(files[1], keep=False)
        with pytest.raises(DatasetError, match="every recording in the folder is marked discarded"):
            build_dataset([folder], tmp_path / "ds3")
    finally:
        (folder / CURATION_FILE).unlink()


def test_a_broken_curation_file_is_a_one_line_error_and_hmc_replay_names_a_missing_path(recorded, tmp_path, capsys):
    from hmc_app.cli import main
    from hmc_app.dataset import build_dataset

    folder, files, _, _ = recorded
    (folder / CURATION_FILE).write_text(json.dumps({"version": 1, "episodes": {files[0].name: "maybe"}}))
    try:
        with pytest.raises(DatasetError, match="not a curation file"):
            build_dataset([folder], tmp_path / "ds")
        with pytest.raises(RecordingError, match="not a curation file"):
            verdict(files[0])
    finally:
        (folder / CURATION_FILE).unlink()
    assert main(["replay", str(tmp_path / "nothing_here")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hmc: error:") and "no such file or folder" in err and "\n" not in err


def test_the_replay_page_in_chromium_moves_the_robot_with_the_timeline(recorded):
    """Real headless Chromium: the canvas is drawn; the timeline slider moved from the
    keyboard (its thumb focused, End) reaches the server, which poses the recorded scene at
    the episode's end, and the rendered canvas changes."""
    from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS
    from hmc_app.teleop.replay import ReplayPage, replay_files

    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} not found: install Debian's chromium package to run the browser test")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    from PIL import Image

    from hmc_app.bench.page_driver import TAB_VIEWPORT

    folder, files, _, sim = recorded
    page_server = ReplayPage(replay_files([files[0]]), port=free_port())
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
            page = browser.new_page(viewport={"width": TAB_VIEWPORT[0], "height": TAB_VIEWPORT[1]})
            page.goto(page_server.url, wait_until="domcontentloaded", timeout=60_000)
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("Time [s]").first.wait_for(timeout=60_000)

            def canvas() -> np.ndarray:
                time.sleep(3.0)  # let the scene stream in and a few frames draw
                box = page.locator("canvas").first.bounding_box(timeout=60_000)
                png = page.screenshot(clip=box, timeout=60_000)
                return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)

            before = canvas()
            assert before.std() > 10.0, "the 3D canvas is blank"
            wrist = sim.model.body("right_wrist_yaw_link").id
            view = page_server._view
            assert view is not None
            start = np.array(view.frames[wrist].position)
            thumb = page.locator("[role=slider]").first
            thumb.focus(timeout=30_000)
            thumb.press("End", timeout=30_000)
            end = time.monotonic() + 30
            while time.monotonic() < end and page_server.time_slider.value < SECONDS - 0.1:
                time.sleep(0.1)
            assert page_server.time_slider.value >= SECONDS - 0.1, page_server.time_slider.value

            def wrist_moved() -> bool:  # the scene is posed by the slider's callback, just after the value
                view = page_server._view
                return view is not None and bool(np.linalg.norm(np.array(view.frames[wrist].position) - start) > 0.02)

            end = time.monotonic() + 10
            while time.monotonic() < end and not wrist_moved():
                time.sleep(0.1)
            assert wrist_moved(), "the replayed scene did not move with the timeline"
            after = canvas()
            assert np.abs(after - before).mean() > 0.5, "the rendered scene did not change"
            browser.close()
    finally:
        page_server.stop()
