"""Dataset building: recorded episodes become policy-rate samples whose values are the
recorded ones, with the unified action's masks, the router target, chunks and stats."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hmc_app.dataset as D
from hmc_app.control import CartesianImpedanceProfile, ExpertProfiles, HybridForcePositionProfile
from hmc_app.dataset import build as B
from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS, rotation_from_6d, rotation_to_6d
from hmc_app.errors import ConfigError, HmcError
from hmc_app.record import EpisodeMeta, EpisodeRecorder, read_episode
from hmc_app.session import ControlSession, OperatorCommand
from hmc_app.sim.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
TICKS = 500  # 1 s at 500 Hz


def _record(
    folder: Path, name: str, task: str, schedule, *, success: bool = True, solve: str = "arm", gain: float | None = None
) -> Path:
    """Record `TICKS` ticks of `task`; `schedule(i, hold)` gives the command streamed at tick i
    (every 10th tick, as an operator at 50 Hz), with joint targets drifting so they change;
    solve: the controller's palm-wrench solve; gain: its observer gain (None: the default)."""
    from hmc_app.control import MetaControllerConfig

    config = MetaControllerConfig(palm_wrench_solve=solve)  # pyright: ignore[reportArgumentType]
    if gain is not None:
        config = dataclasses.replace(config, observer_gain=gain)
    session = ControlSession(Simulation(task), camera_every=20, config=config)
    hold = session.hold_command()
    rec = EpisodeRecorder(
        name, folder=folder, meta=EpisodeMeta.from_session(session, operator="test"), chunk_seconds=0.25
    ).attach(session)
    for i in range(TICKS):
        if i % 10 == 0:
            cmd = schedule(i, hold)
            q_d = hold.targets.q_d.copy()
            q_d[3] += 0.0005 * i  # left shoulder pitch drifts: every command differs
            session.command(dataclasses.replace(cmd, targets=dataclasses.replace(cmd.targets, q_d=q_d)))
        session.step()
    return rec.close(success=success and i > 0, stages={"grasped": success})


_CART = ExpertProfiles(cartesian_impedance=CartesianImpedanceProfile.uniform(150.0))
_HYB = ExpertProfiles(
    cartesian_impedance=CartesianImpedanceProfile.uniform(150.0),
    hybrid=HybridForcePositionProfile.pressing("right", [0.0, 0.0, -1.0], 10.0),
)


def _switching(i: int, hold: OperatorCommand) -> OperatorCommand:
    """Position, then Cartesian impedance from 0.3 s, then a hybrid/joint-impedance blend from 0.7 s."""
    if i < 150:
        return dataclasses.replace(hold, weights=np.array([1.0, 0, 0, 0]), modality=0, profiles=ExpertProfiles())
    if i < 350:
        wb = dataclasses.replace(hold.whole_body, base_height=hold.whole_body.base_height - 0.02)
        return dataclasses.replace(hold, weights=np.array([0, 0, 1.0, 0]), modality=2, profiles=_CART, whole_body=wb)
    wb = dataclasses.replace(hold.whole_body, base_height=hold.whole_body.base_height - 0.02)
    return dataclasses.replace(hold, weights=np.array([0, 0.3, 0, 0.7]), modality=3, profiles=_HYB, whole_body=wb)


def _position(i: int, hold: OperatorCommand) -> OperatorCommand:
    return dataclasses.replace(hold, weights=np.array([1.0, 0, 0, 0]), modality=0)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recordings")
    return [
        _record(folder, "switching", "lift_bottle", _switching),
        _record(folder, "position", "wipe_table", _position),
    ]


@pytest.fixture(scope="module")
def built(recordings, tmp_path_factory):
    out = tmp_path_factory.mktemp("ds") / "dataset"
    D.build_dataset(recordings, out, rate=25.0, image_size=32, chunk=4)
    return D.load_dataset(out)


def test_samples_are_taken_at_the_policy_rate_from_the_first_command(built, recordings):
    assert [e["name"] for e in built.episodes] == ["switching", "position"]
    ep = read_episode(recordings[0])
    first = built.episode_slice(0)
    times = built.arrays["time"][first]
    assert times[0] == pytest.approx(ep.command.time[0])
    np.testing.assert_allclose(np.diff(times), 0.04, atol=1e-9)
    assert times[-1] <= ep.time[-1] < times[-1] + 0.04
    assert built.episodes[0]["start"] == 0 and built.episodes[0]["end"] == built.episodes[1]["start"]
    assert built.episodes[1]["end"] == len(built)
    meta = built.episodes[0]
    assert (meta["task"], meta["variation"], meta["seed"], meta["success"]) == ("lift_bottle", "seen", 0, True)
    assert meta["stages"] == {"grasped": True} and meta["closed_cleanly"] and not meta["position_only"]
    assert np.array_equal(built.arrays["frame_index"][first], np.arange(first.stop - first.start))


def test_actions_are_the_recorded_command_at_the_sampled_ticks(built, recordings):
    ep = read_episode(recordings[0])
    sl = built.episode_slice(0)
    times = built.arrays["time"][sl]
    held = ep.command.at(times)
    prof = ep.profiles.at(times)
    parts = ACTION_LAYOUT.split(built.arrays["action"][sl])
    np.testing.assert_allclose(parts["q_d"], held["q_d"], atol=1e-6)
    np.testing.assert_allclose(parts["weights"], held["weights"], atol=1e-7)
    np.testing.assert_allclose(parts["palm_position"], held["palm_position"], atol=1e-6)
    np.testing.assert_allclose(rotation_from_6d(parts["palm_rotation_6d"]), held["palm_rotation"], atol=1e-5)
    assert np.array_equal(built.arrays["modality"][sl], held["modality"])
    # The modality is what the controller status reported at the same ticks.
    tick = np.searchsorted(ep.time, times)
    assert np.array_equal(built.arrays["modality"][sl], ep.modality[tick])
    assert set(np.unique(held["modality"])) == {0, 2, 3}
    hyb = held["modality"] == 3
    np.testing.assert_allclose(parts["hybrid.force"][hyb], prof["hybrid.force"][hyb], atol=1e-6)
    np.testing.assert_allclose(
        parts["cartesian_impedance.stiffness"][held["modality"] == 2],
        prof["cartesian_impedance.stiffness"][held["modality"] == 2],
        atol=1e-5,
    )
    wb = built.arrays["whole_body"][sl]
    np.testing.assert_allclose(wb[:, 3], ep.whole_body.at(times)["base_height"], atol=1e-6)
    np.testing.assert_array_equal(parts["whole_body"], wb)
    # Proprioception is the robot state at the same ticks.
    pro = built.arrays["proprio"][sl]
    np.testing.assert_allclose(pro[:, :17], ep.state.q[tick], atol=1e-6)
    np.testing.assert_allclose(pro[:, -6:], ep.wrench_estimate.right[tick], atol=1e-4)


def test_masks_zero_exactly_the_fields_of_experts_that_do_not_apply(built):
    sl = built.episode_slice(0)
    action, mask = built.arrays["action"][sl], built.arrays["action_mask"][sl]
    modality = built.arrays["modality"][sl]
    assert np.all(action[~mask] == 0)
    expect = {0: {"position"}, 2: {"cartesian_impedance"}, 3: {"joint_impedance", "hybrid"}}
    for m, experts in expect.items():
        rows = mask[modality == m]
        assert len(rows)
        for group in EXPERTS:
            assert np.all(rows[:, ACTION_LAYOUT.group_mask(group)] == (group in experts)), (m, group)
        for group in ("shared", "router", "whole_body"):
            assert rows[:, ACTION_LAYOUT.group_mask(group)].all()
    # Applying fields keep their (non-zero) values: the hybrid force set-point is there.
    hyb = ACTION_LAYOUT.split(action[modality == 3])["hybrid.force"]
    assert np.allclose(hyb[:, 1, 2], 10.0)


def test_router_target_is_a_smoothed_one_hot_that_converges_after_a_switch(built, recordings):
    ep = read_episode(recordings[0])
    t_switch = ep.command.time[np.flatnonzero(ep.command.modality == 2)[0]]
    sl = built.episode_slice(0)
    g = built.arrays["router_target"][sl].astype(float)
    modality = built.arrays["modality"][sl]
    times = built.arrays["time"][sl]
    assert np.all(g >= 0) and np.allclose(g.sum(axis=1), 1.0, atol=1e-5)
    switch = np.flatnonzero(np.diff(modality))[0] + 1
    assert modality[switch] == 2
    assert 0.05 < g[switch, 2] < 0.5  # smoothed, not a step
    # First-order with tau = 0.2 s run at the control rate: dt after the switch tick the new
    # modality holds 1 - exp(-(dt + 1 tick) / tau) (the switch tick itself is one filter step).
    for k in range(switch, switch + 5):
        dt = times[k] - t_switch + 0.002
        assert g[k, 2] == pytest.approx(1 - np.exp(-dt / 0.2), abs=1e-4)
    assert g[switch - 1, 0] > 0.99 and built.arrays["router_valid"][sl].all()
    filt = built.meta["router_filter"]
    assert filt["time_constant_s"] == 0.2 and "exp" in filt["update"]


def test_router_filter_converges_to_the_modality():
    t = np.arange(0, 2.0, 0.002)
    m = np.where(t < 0.5, 1, 3)
    g = D.router_target(t, m, 0.2)
    assert np.allclose(g.sum(axis=1), 1.0)
    assert g[np.searchsorted(t, 0.5 + 1.0), 3] > 0.99  # 5 tau after the switch
    assert np.array_equal(D.router_target(t, m, 0.0), np.eye(4)[m])


def test_action_chunk_step_k_is_the_action_k_samples_later(built):
    i = 3
    s, s1 = built[i], built[i + 1]
    assert s["action_chunk"].shape == (4, ACTION_LAYOUT.size)
    np.testing.assert_array_equal(s["action_chunk"][0], s["action"])
    np.testing.assert_array_equal(s["action_chunk"][1], s1["action"])
    np.testing.assert_array_equal(s["action_chunk_mask"][1], s1["action_mask"])
    assert s["action_chunk_valid"].all()
    np.testing.assert_array_equal(s["router_target_chunk"][1], s1["router_target"])
    np.testing.assert_array_equal(s["whole_body_chunk"][1], s1["whole_body"])
    last = built.episodes[0]["end"] - 2  # two real steps, then padding (the next episode is not used)
    tail = built[last]
    assert list(tail["action_chunk_valid"]) == [True, True, False, False]
    assert np.all(tail["action_chunk"][2:] == 0) and not tail["action_chunk_mask"][2:].any()
    assert np.all(tail["router_target_chunk"][2:] == 0)
    assert built[last + 2]["episode_index"] == 1


def test_images_are_the_latest_head_camera_frame_resized(built, recordings):
    ep = read_episode(recordings[0])
    sl = built.episode_slice(0)
    img = built.arrays["image"][sl]
    assert img.shape[1:] == (32, 32, 3) and img.dtype == np.uint8 and built.arrays["image_valid"][sl].all()
    times = built.arrays["time"][sl]
    j = np.searchsorted(ep.images.times, times[5] + 1e-9, side="right") - 1
    from PIL import Image

    expect = np.asarray(Image.fromarray(ep.images[j]).resize((32, 32), Image.Resampling.BILINEAR))
    assert np.array_equal(img[5], expect)
    assert img[5].std() > 1.0  # a real picture, not a blank


def test_stats_match_numpy_over_the_valid_entries(built):
    action, mask = built.arrays["action"].astype(float), built.arrays["action_mask"]
    for name in ("q_d", "cartesian_impedance.stiffness", "hybrid.force", "weights"):
        f = ACTION_LAYOUT[name]
        a, m = action[:, f.slice], mask[:, f.slice]
        st = built.stats["action"][name]
        for j in range(f.size):
            v = a[m[:, j], j]
            assert st["count"][j] == len(v)
            np.testing.assert_allclose(st["mean"][j], v.mean(), rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(st["std"][j], v.std(), rtol=1e-5, atol=1e-7)
            assert st["min"][j] == pytest.approx(v.min()) and st["max"][j] == pytest.approx(v.max())
    # Cartesian stiffness only counts the steps where that expert applied.
    assert built.stats["action"]["cartesian_impedance.stiffness"]["count"][0] == int(
        (built.arrays["modality"] == 2).sum()
    )
    pro = built.arrays["proprio"].astype(float)
    np.testing.assert_allclose(built.stats_vector("proprio")["mean"], pro.mean(axis=0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(built.stats_vector("proprio")["std"], pro.std(axis=0), rtol=1e-4, atol=1e-6)
    px = built.arrays["image"][built.arrays["image_valid"]].reshape(-1, 3) / 255.0
    np.testing.assert_allclose(built.stats["image"]["mean"], px.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(built.stats["image"]["std"], px.std(axis=0), rtol=1e-5)


def test_recordings_without_a_script_have_no_phase(built):
    assert (np.asarray(built.arrays["phase"]) == -1).all()
    assert all(e["phases"] == [] for e in built.episodes)


def test_loaded_arrays_are_memory_mapped_and_described_in_meta(built):
    assert all(isinstance(a, np.memmap) for a in built.arrays.values())
    meta = json.loads((built.path / "meta.json").read_text())
    assert meta["format"] == "hmc-dataset" and meta["schema_version"] == D.DATASET_SCHEMA_VERSION
    assert meta["num_samples"] == len(built) and meta["arrays"]["action"]["shape"] == [len(built), ACTION_LAYOUT.size]
    assert built.layout == ACTION_LAYOUT and built[0]["image"].shape == (32, 32, 3)
    assert not any(p.name.startswith("dataset.tmp") for p in built.path.parent.iterdir())


def test_position_only_masks_every_other_expert_and_the_router(recordings, tmp_path):
    out = D.build_dataset(recordings, tmp_path / "pos", image_size=16, position_only=True)
    ds = D.load_dataset(out)
    assert ds.meta["position_only"] and all(e["position_only"] for e in ds.episodes)
    assert ds.arrays["position_only"].all() and not ds.arrays["router_valid"].any()
    mask, action = ds.arrays["action_mask"], ds.arrays["action"]
    keep = (
        ACTION_LAYOUT.group_mask("shared")
        | ACTION_LAYOUT.group_mask("position")
        | ACTION_LAYOUT.group_mask("whole_body")
    )
    assert mask[:, keep].all() and not mask[:, ~keep].any() and np.all(action[:, ~keep] == 0)
    assert np.allclose(ds.arrays["router_target"], [1, 0, 0, 0])
    # The switching episode did use other experts: counted, so it is visible.
    assert ds.episodes[0]["non_position_samples"] > 0 and ds.episodes[1]["non_position_samples"] == 0
    assert ds.stats["router_target"]["count"] == [0, 0, 0, 0]


def test_successful_only_skips_the_episodes_recorded_as_failures(recordings, tmp_path):
    failed = _record(tmp_path, "failed", "lift_bottle", _position, success=False)
    out = D.build_dataset([*recordings, failed], tmp_path / "ok", image_size=16, successful_only=True)
    ds = D.load_dataset(out)
    assert [Path(e["file"]).name for e in ds.episodes] == [Path(r).name for r in recordings]
    assert ds.meta["skipped"] == [{"file": str(failed), "reason": "not a successful episode"}]
    every = D.load_dataset(D.build_dataset([*recordings, failed], tmp_path / "all", image_size=16))
    assert len(every.episodes) == 3 and len(every) > len(ds)


def test_a_failing_build_leaves_nothing_behind(recordings, tmp_path, monkeypatch):
    real = B.episode_samples
    calls = []

    def flaky(ep, s):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(ep, s)

    monkeypatch.setattr(B, "episode_samples", flaky)
    with pytest.raises(RuntimeError):
        D.build_dataset(recordings, tmp_path / "ds", image_size=16)
    assert list(tmp_path.iterdir()) == []


def test_a_parallel_build_is_the_serial_build(recordings, tmp_path):
    """--workers K reads the recordings in K processes; the dataset (arrays, episodes,
    skipped list, statistics) and the log's order are those of the one-process build."""
    failed = _record(tmp_path, "failed", "lift_bottle", _position, success=False)
    files = [recordings[0], failed, recordings[1]]
    logs = {1: [], 2: []}
    built = {
        k: D.load_dataset(
            D.build_dataset(
                files, tmp_path / f"w{k}", image_size=16, successful_only=True, workers=k, log=logs[k].append
            )
        )
        for k in (1, 2)
    }
    one, two = built[1], built[2]
    assert logs[1] == logs[2] and len(logs[2]) == 3 and "skipped" in logs[2][1]
    assert [e["name"] for e in two.episodes] == ["switching", "position"] and len(two.meta["skipped"]) == 1
    for name in one.arrays:
        assert np.array_equal(one.arrays[name], two.arrays[name]), name
    strip = lambda m: {k: v for k, v in m.items() if k != "created"}  # noqa: E731
    assert strip(one.meta) == strip(two.meta)
    with pytest.raises(ConfigError, match="--workers"):
        D.build_dataset(files, tmp_path / "bad", workers=0)


def test_a_failing_parallel_build_leaves_nothing_behind(recordings, tmp_path):
    """A worker process fails on the second of three recordings (cut short, as by a crash): the build
    says which and why, and leaves no dataset or parts behind."""
    cut = tmp_path / "inputs" / "crashed.mcap"
    cut.parent.mkdir()
    data = Path(recordings[1]).read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(D.DatasetError, match=r"crashed\.mcap: the recording was not closed cleanly"):
        D.build_dataset([recordings[0], cut, recordings[1]], out / "ds", image_size=16, workers=2)
    assert list(out.iterdir()) == []


def test_a_rebuild_replaces_a_dataset_only_with_overwrite(recordings, tmp_path):
    out = D.build_dataset(recordings[1:], tmp_path / "ds", image_size=16)
    with pytest.raises(D.DatasetError, match="already holds a dataset; pass --overwrite"):
        D.build_dataset(recordings, out, image_size=16)
    D.build_dataset(recordings, out, image_size=16, overwrite=True)
    assert len(D.load_dataset(out).episodes) == 2 and sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_truncated_recordings_need_recover(recordings, tmp_path):
    data = recordings[0].read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(D.DatasetError, match=r"crashed\.mcap: the recording was not closed cleanly.*--recover"):
        D.build_dataset([cut], tmp_path / "ds")
    assert not (tmp_path / "ds").exists()
    ds = D.load_dataset(D.build_dataset([cut], tmp_path / "ds", image_size=16, recover=True))
    assert len(ds) > 0 and not ds.episodes[0]["closed_cleanly"] and ds.episodes[0]["success"] is None


@pytest.mark.parametrize("case", ["empty", "missing", "not-mcap", "out-not-dataset", "empty-folder"])
def test_bad_inputs_give_one_clear_error(case, recordings, tmp_path):
    out = tmp_path / "ds"
    inputs = [str(recordings[0])]
    expect = {
        "empty": "no recordings given",
        "missing": "nope.mcap: no such file",
        "not-mcap": "notes.mcap: not an MCAP file",
        "out-not-dataset": "is not an hmc dataset",
        "empty-folder": "holds no .mcap recordings",
    }[case]
    if case == "empty":
        inputs = []
    elif case == "missing":
        inputs = [str(tmp_path / "nope.mcap")]
    elif case == "not-mcap":
        (tmp_path / "notes.mcap").write_text("hello")
        inputs = [str(tmp_path / "notes.mcap")]
    elif case == "out-not-dataset":
        out.mkdir()
        (out / "thesis.tex").write_text("precious")
    elif case == "empty-folder":
        (tmp_path / "empty").mkdir()
        inputs = [str(tmp_path / "empty")]
    with pytest.raises(HmcError, match=expect):
        D.build_dataset(inputs, out)
    if case == "out-not-dataset":
        assert (out / "thesis.tex").read_text() == "precious"
    else:
        assert not out.exists()


def test_loading_something_that_is_not_a_dataset_is_one_error(tmp_path):
    with pytest.raises(D.DatasetError, match="no meta.json"):
        D.load_dataset(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"format": "hmc-dataset", "schema_version": 99}))
    with pytest.raises(D.DatasetError, match="schema version 99"):
        D.load_dataset(tmp_path)


def test_rotation_6d_round_trip():
    r = HybridForcePositionProfile.pressing("left", [0.0, 0.6, -0.8], 5.0).task_frame
    np.testing.assert_allclose(rotation_from_6d(rotation_to_6d(r)), r, atol=1e-12)


def _hmc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hmc_app.cli", *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def test_cli_builds_a_dataset_and_reports_user_mistakes_in_one_line(recordings, tmp_path):
    out = tmp_path / "ds"
    r = _hmc("data", "build", *map(str, recordings), "--out", str(out), "--image-size", "16", "--position-only")
    assert r.returncode == 0, r.stderr
    assert "(position-only)" in r.stdout and "from 2 episodes" in r.stdout
    assert D.load_dataset(out).meta["position_only"]
    for args, msg in (
        (["--out", str(tmp_path / "x")], "no recordings given"),
        ([str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x")], "no such file"),
        ([str(recordings[0]), "--out", str(out)], "already holds a dataset"),
        ([str(recordings[0]), "--out", str(tmp_path / "x"), "--rate", "0"], "--rate must be"),
    ):
        r = _hmc("data", "build", *args)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hmc: error:") and msg in lines[0], r.stderr


def test_a_dataset_keeps_its_recordings_palm_wrench_solve_and_refuses_to_mix_two(recordings, built, tmp_path):
    assert built.meta["palm_wrench_solve"] == "arm" and {e["palm_wrench_solve"] for e in built.episodes} == {"arm"}
    joint = _record(tmp_path, "joint", "lift_bottle", _position, solve="joint")
    ds = D.load_dataset(D.build_dataset([joint], tmp_path / "joint_ds", image_size=16))
    assert ds.meta["palm_wrench_solve"] == "joint"
    with pytest.raises(D.DatasetError, match="mix palm-wrench solves"):
        D.build_dataset([recordings[0], joint], tmp_path / "mixed", image_size=16)
    assert not (tmp_path / "mixed").exists()


def test_a_dataset_keeps_its_recordings_observer_gain_and_refuses_to_mix_two(recordings, built, tmp_path):
    """The observer's gain decides how fast the recorded palm wrenches follow a contact: a
    dataset names its recordings' one gain, and recordings of two gains are refused."""
    from hmc_app.control.force_estimator import OBSERVER_GAIN

    assert built.meta["observer_gain"] == OBSERVER_GAIN
    assert {e["observer_gain"] for e in built.episodes} == {OBSERVER_GAIN}
    slow = _record(tmp_path, "slow", "lift_bottle", _position, gain=40.0)
    ds = D.load_dataset(D.build_dataset([slow], tmp_path / "slow_ds", image_size=16))
    assert ds.meta["observer_gain"] == 40.0
    with pytest.raises(D.DatasetError, match="mix observer gains"):
        D.build_dataset([recordings[0], slow], tmp_path / "mixed", image_size=16)
    assert not (tmp_path / "mixed").exists()
