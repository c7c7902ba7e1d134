"""LeRobot export: real recordings are built into a dataset and exported; the parquet rows,
images and metadata read back with pyarrow equal the dataset they came from."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

import hmc_app.dataset as D  # noqa: E402
from hmc_app.dataset import export_lerobot as X  # noqa: E402
from hmc_app.dataset.action_layout import ACTION_LAYOUT, EXPERTS  # noqa: E402
from hmc_app.errors import HmcError  # noqa: E402
from test_dataset import built, recordings  # noqa: E402,F401  (tests/ is on sys.path under pytest; the fixtures too)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def exported(built, tmp_path_factory):
    return X.export_lerobot(built.path, tmp_path_factory.mktemp("lr") / "lerobot")


def _frames(root: Path):
    """Every data file of an export, in chunk/file order, as one table."""
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    assert files
    return pa.concat_tables([pq.read_table(f) for f in files])


def _column(table, name: str) -> np.ndarray:
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        return col.values.to_numpy(zero_copy_only=False).reshape(len(col), col.type.list_size)
    return col.to_numpy(zero_copy_only=False)


def _info(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


def test_info_json_describes_the_frames_that_are_there(exported, built):
    info = _info(exported)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 25 and info["robot_type"] == "unitree_g1"
    assert info["total_frames"] == len(built) and info["total_episodes"] == 2 and info["total_tasks"] == 2
    assert info["splits"] == {"train": "0:2"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["chunks_size"] == 1000 and info["data_files_size_in_mb"] == 100
    frames = _frames(exported)
    assert frames.num_rows == info["total_frames"]
    assert set(frames.column_names) == set(info["features"])
    for name, ft in info["features"].items():
        col = frames.column(name)
        if ft["dtype"] == "image":
            assert ft["shape"] == [32, 32, 3] and ft["names"] == ["height", "width", "channels"]
            assert pa.types.is_struct(col.type) and {f.name for f in col.type} == {"bytes", "path"}
        elif ft["shape"] == [1]:
            assert not pa.types.is_list(col.type) and not pa.types.is_fixed_size_list(col.type), name
            assert col.type.to_pandas_dtype() == np.dtype(ft["dtype"]), name
        else:
            assert col.type.list_size == ft["shape"][0] and col.type.value_type.to_pandas_dtype() == np.dtype(
                ft["dtype"]
            )
        if ft["names"] is not None and ft["dtype"] != "image":
            assert len(ft["names"]) == ft["shape"][0] and len(set(ft["names"])) == len(ft["names"]), name
    feats = info["features"]
    assert feats["hmc.action_unified"]["shape"] == [ACTION_LAYOUT.size] == [186]
    names = feats["action"]["names"]
    assert names[:3] == ["palm_position.left.x", "palm_position.left.y", "palm_position.left.z"]
    assert "q_d.left_shoulder_pitch" in names and "weights.hybrid" in names and "whole_body.vx" in names
    used = [n for f in ACTION_LAYOUT if built.arrays["action_mask"][:, f.slice].any() for n in X._entry_names(f)]
    assert names == used and feats["action"]["shape"] == [len(names)]  # fields that apply somewhere
    assert feats["observation.state"]["shape"] == [53] and feats["observation.state"]["names"][0] == "q.waist_yaw"
    for key in feats:  # only the policy's real inputs and output carry LeRobot's policy prefixes
        assert not key.startswith(("observation", "action")) or key in (
            "observation.state",
            "observation.images.head",
            "action",
        )


def test_parquet_rows_equal_the_dataset_arrays(exported, built):
    frames = _frames(exported)
    a = built.arrays
    assert np.array_equal(_column(frames, "observation.state"), a["proprio"])
    assert np.array_equal(_column(frames, "hmc.action_unified"), a["action"])
    assert np.array_equal(_column(frames, "hmc.action_mask"), a["action_mask"])
    # `action`: the unified action's entries of the fields the data uses, where they apply.
    names = [n for f in ACTION_LAYOUT for n in X._entry_names(f)]
    policy = _column(frames, "action")
    info = json.loads((exported / "meta" / "info.json").read_text())
    columns = [names.index(n) for n in info["features"]["action"]["names"]]
    applies = a["action_mask"][:, columns]
    assert np.array_equal(policy[applies], a["action"][:, columns][applies])
    assert applies.any(axis=0).all()  # every exported column applies somewhere
    assert np.array_equal(_column(frames, "hmc.modality"), a["modality"])
    assert np.array_equal(_column(frames, "hmc.router_target"), a["router_target"])
    assert np.array_equal(_column(frames, "hmc.router_valid"), a["router_valid"])
    assert np.array_equal(_column(frames, "hmc.whole_body"), a["whole_body"])
    assert np.array_equal(_column(frames, "hmc.camera_valid"), a["image_valid"])
    assert np.array_equal(_column(frames, "hmc.position_only"), a["position_only"])
    assert np.array_equal(_column(frames, "hmc.robot_time"), a["time"])
    assert np.array_equal(_column(frames, "episode_index"), a["episode_index"])
    assert np.array_equal(_column(frames, "frame_index"), a["frame_index"])
    assert np.array_equal(_column(frames, "index"), np.arange(len(built)))
    assert np.array_equal(_column(frames, "timestamp"), (a["frame_index"] / 25).astype(np.float32))
    # The per-expert fields are the action's entries of each group, in layout order.
    for g in X.ACTION_GROUPS:
        assert np.array_equal(_column(frames, f"hmc.action.{g}"), a["action"][:, ACTION_LAYOUT.group_mask(g)]), g
    applies = _column(frames, "hmc.expert_applies")
    for i, g in enumerate(EXPERTS):
        assert np.array_equal(applies[:, i], a["action_mask"][:, ACTION_LAYOUT.group_mask(g)].all(axis=1)), g
    # Episode 0 switches experts: the Cartesian expert applies exactly where the modality is 2.
    ep0 = _column(frames, "episode_index") == 0
    assert np.array_equal(applies[ep0, 2], a["modality"][ep0] == 2)
    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    texts = dict(zip(_column(tasks, "task_index").tolist(), tasks.column("task").to_pylist()))
    assert [texts[i] for i in _column(frames, "task_index")[[0, -1]]] == [
        X.TASK_TEXT["lift_bottle"],
        X.TASK_TEXT["wipe_table"],
    ]


def test_images_decode_to_the_source_images(exported, built):
    from PIL import Image

    frames = _frames(exported)
    images = frames.column("observation.images.head").to_pylist()
    assert len(images) == len(built)
    for i in range(len(built)):
        with Image.open(io.BytesIO(images[i]["bytes"])) as im:
            assert im.format == "PNG"
            assert np.array_equal(np.asarray(im.convert("RGB")), built.arrays["image"][i]), i
    assert built.arrays["image"][5].std() > 1.0  # real pictures


def test_only_image_features_have_image_in_their_name(exported):
    """LeRobot's statistics aggregation (used when episodes are deleted, merged or added)
    takes every feature whose name contains "image" for an image and expects (3, 1, 1)
    statistics; a bool named so made its dataset tools fail on the export."""
    for name, ft in _info(exported)["features"].items():
        assert ("image" in name) == (ft["dtype"] in ("image", "video")), name


def test_episode_table_stats_and_tasks_agree_with_the_dataset(exported, built):
    eps = pq.read_table(exported / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == [0, 1]
    for e, src in zip(eps, built.episodes):
        assert (e["dataset_from_index"], e["dataset_to_index"], e["length"]) == (
            src["start"],
            src["end"],
            src["length"],
        )
        assert (e["data/chunk_index"], e["data/file_index"]) == (0, 0)
        assert e["hmc/name"] == src["name"] and e["hmc/task"] == src["task"] and e["hmc/success"] is src["success"]
        assert e["tasks"] == [X.TASK_TEXT[src["task"]]]
        sl = built.episode_slice(e["episode_index"])
        np.testing.assert_allclose(
            e["stats/hmc.action_unified/mean"],
            built.arrays["action"][sl].astype(float).mean(axis=0),
            rtol=1e-6,
            atol=1e-9,
        )
        assert e["stats/action/count"] == [src["length"]]
        assert np.array(e["stats/observation.images.head/mean"]).shape == (3, 1, 1)
        # per-episode quantiles, as LeRobot's writer stores them: deleting or merging
        # episodes re-aggregates the dataset's stats from these (quantile normalisation)
        np.testing.assert_allclose(
            e["stats/hmc.action_unified/q50"], np.quantile(built.arrays["action"][sl].astype(float), 0.5, axis=0)
        )
        assert np.array(e["stats/observation.images.head/q99"]).shape == (3, 1, 1)
        px = np.asarray(built.arrays["image"][sl]).reshape(-1, 3).astype(float) / 255.0
        for q in ("q01", "q50", "q99"):  # image quantiles over every pixel, as numpy's default rule
            np.testing.assert_allclose(
                np.ravel(e[f"stats/observation.images.head/{q}"]), np.quantile(px, int(q[1:]) / 100, axis=0), atol=1e-12
            )
    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    assert tasks.column("task").to_pylist() == [X.TASK_TEXT["lift_bottle"], X.TASK_TEXT["wipe_table"]]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # pandas restores the index
    stats = json.loads((exported / "meta" / "stats.json").read_text())
    action = built.arrays["action"].astype(float)
    unified = stats["hmc.action_unified"]
    np.testing.assert_allclose(unified["mean"], action.mean(axis=0), rtol=1e-6, atol=1e-9)
    std = action.std(axis=0)
    np.testing.assert_allclose(unified["std"], np.where(std > X.STD_FLOOR, std, 1.0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(unified["q50"], np.quantile(action, 0.5, axis=0), atol=1e-9)
    # Mean/std normalisation of every numeric feature, as LeRobot does it, is finite.
    frames = _frames(exported)
    for name, st in stats.items():
        if name == "observation.images.head" or "std" not in st:
            continue
        x = _column(frames, name).astype(float).reshape(len(built), -1)
        z = (x - np.asarray(st["mean"])) / np.asarray(st["std"])
        assert np.isfinite(z).all(), name
    assert (
        stats["action"]["count"] == [len(built)]
        and stats["observation.state"]["min"] == built.arrays["proprio"].astype(float).min(axis=0).tolist()
    )
    px = built.arrays["image"].reshape(-1, 3) / 255.0
    np.testing.assert_allclose(np.array(stats["observation.images.head"]["mean"]).ravel(), px.mean(axis=0), rtol=1e-9)
    assert set(stats) == set(_info(exported)["features"])
    assert json.loads((exported / "meta" / "hmc_dataset.json").read_text()) == built.meta


def test_recordings_export_directly_as_their_build_would(recordings, exported, tmp_path):
    out = X.export_lerobot(recordings, tmp_path / "direct", build_options={"image_size": 32, "chunk": 4})
    a, b = _frames(exported), _frames(out)
    for name in ("action", "observation.state", "hmc.router_target", "observation.images.head", "index"):
        assert a.column(name).equals(b.column(name)), name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["direct"]  # the temporary build is gone
    assert not (out / "_hmc_dataset").exists()


def test_episodes_go_to_new_data_files_past_the_size_limit(built, tmp_path):
    out = X.export_lerobot(built.path, tmp_path / "small", data_file_mb=0.01)
    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [(e["data/chunk_index"], e["data/file_index"]) for e in eps] == [(0, 0), (0, 1)]
    for e in eps:  # each file holds its episodes whole
        t = pq.read_table(out / X.DATA_PATH.format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"]))
        assert _column(t, "episode_index").tolist() == [e["episode_index"]] * e["length"]
    assert np.array_equal(_column(_frames(out), "hmc.action_unified"), built.arrays["action"])


def test_a_failing_export_leaves_nothing_behind(built, tmp_path, monkeypatch):
    real = X._episode_columns
    calls = []

    def flaky(*args):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(*args)

    monkeypatch.setattr(X, "_episode_columns", flaky)
    with pytest.raises(RuntimeError):
        X.export_lerobot(built.path, tmp_path / "lr")
    assert list(tmp_path.iterdir()) == []


def test_an_export_is_replaced_only_with_overwrite(built, tmp_path):
    out = X.export_lerobot(built.path, tmp_path / "lr")
    with pytest.raises(D.DatasetError, match="already holds a LeRobot dataset; pass --overwrite"):
        X.export_lerobot(built.path, out)
    (out / "stale.txt").write_text("old")
    X.export_lerobot(built.path, out, overwrite=True)
    assert not (out / "stale.txt").exists() and _info(out)["total_frames"] == len(built)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr"]


def test_a_dataset_at_a_fractional_rate_is_refused(recordings, tmp_path):
    ds = D.build_dataset(recordings[1:], tmp_path / "ds", rate=12.5, image_size=16)
    with pytest.raises(D.DatasetError, match=r"built at 12.5 Hz, but LeRobot needs a whole number"):
        X.export_lerobot(ds, tmp_path / "lr")
    assert not (tmp_path / "lr").exists()


def _hmc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hmc_app.cli", *args], capture_output=True, text=True, timeout=300, cwd=ROOT
    )


def test_cli_exports_and_reports_user_mistakes_in_one_line(built, recordings, tmp_path):
    out = tmp_path / "lr"
    r = _hmc("data", "export-lerobot", str(built.path), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "LeRobot v3.0" in r.stdout and f"{len(built)} frames at 25 fps in 2 episodes" in r.stdout
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("x")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "meta.json").write_text("{}")
    cases = [
        ([], "no input given"),
        ([str(tmp_path / "missing.mcap")], "missing.mcap: no such file"),
        ([str(tmp_path / "notes")], "neither an hmc dataset (no meta.json) nor a folder of .mcap recordings"),
        ([str(tmp_path / "foreign")], "foreign: not an hmc dataset"),
        ([str(built.path), "--out", str(out)], "already holds a LeRobot dataset"),
        ([str(built.path), "--out", str(tmp_path / "notes")], "is not empty and is not a LeRobot dataset"),
        ([str(built.path), "--rate", "30"], "build options (rate) apply to recordings only"),
        ([str(recordings[0]), "--rate", "12.5"], "LeRobot needs a whole number of frames per second"),
    ]
    for args, msg in cases:
        if "--out" not in args:
            args = args + ["--out", str(tmp_path / "x")]
        r = _hmc("data", "export-lerobot", *args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("hmc: error:") and msg in lines[0], (args, r.stderr)
    assert not (tmp_path / "x").exists() and (tmp_path / "notes" / "a.txt").read_text() == "x"
    assert not any(p.name.startswith(("x.tmp", "lr.tmp")) for p in tmp_path.iterdir())


def test_bad_inputs_to_the_function_are_hmc_errors(tmp_path):
    with pytest.raises(HmcError, match="no recordings given"):
        X.export_lerobot([], tmp_path / "lr")
    assert not (tmp_path / "lr").exists()


def test_lerobot_itself_loads_the_export(exported, built):
    """Only where LeRobot's dataset code is installed (`lerobot`, or its standalone copy
    `lerobot-dataset`, module `ledataset`); neither is a dependency of hmc_app."""
    import importlib

    for module in ("lerobot.datasets.lerobot_dataset", "ledataset.datasets.lerobot_dataset"):
        try:
            lerobot_dataset = importlib.import_module(module)
            break
        except ImportError:
            continue
    else:
        pytest.skip("LeRobot's dataset code (lerobot or lerobot-dataset) is not installed")
    ds = lerobot_dataset.LeRobotDataset("local/hmc_export", root=exported)
    assert ds.num_frames == len(built) and ds.num_episodes == 2 and ds.fps == 25
    item = ds[7]
    plan = X.policy_action(built)
    np.testing.assert_array_equal(
        item["action"].numpy(), plan.of(built.arrays["action"][7:8], built.arrays["action_mask"][7:8])[0]
    )
    np.testing.assert_array_equal(item["hmc.action_unified"].numpy(), built.arrays["action"][7])
    np.testing.assert_array_equal(item["observation.state"].numpy(), built.arrays["proprio"][7])
    img = item["observation.images.head"].numpy()  # (3, H, W) float in [0, 1]
    np.testing.assert_allclose(img.transpose(1, 2, 0) * 255, built.arrays["image"][7], atol=0.5)


def test_a_single_expert_export_gives_lerobot_an_action_it_can_normalise(recordings, tmp_path):
    """One task teleoperated with the position expert only: `action` holds the targets, the
    weights, the whole-body command and the position gains, not the other experts' fields
    (zeros throughout, which LeRobot's mean/std normalisation divided by zero), and every
    numeric feature normalises to finite values with the written statistics."""
    out = X.export_lerobot(recordings[1], tmp_path / "pos", build_options={"image_size": 32, "chunk": 4})
    info = _info(out)
    names = info["features"]["action"]["names"]
    assert any(n.startswith("position.kp.") for n in names) and "weights.position" in names
    assert not any(n.startswith(("joint_impedance.", "cartesian_impedance.", "hybrid.")) for n in names)
    stats = json.loads((out / "meta" / "stats.json").read_text())
    frames = _frames(out)
    n = info["total_frames"]
    for name, st in stats.items():
        if name == "observation.images.head":
            continue
        x = _column(frames, name).astype(float).reshape(n, -1)
        assert np.isfinite((x - np.asarray(st["mean"])) / np.asarray(st["std"])).all(), name
        assert min(st["std"]) > 0, name
