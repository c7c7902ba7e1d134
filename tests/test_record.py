"""Episode recording: what a ControlSession did comes back from the MCAP file, a killed
recording still reads back, and bad files get one clear error."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import Writer

from hmc_app.bench.recorder_faults import start_recorder_process
from hmc_app.control import EXPERTS
from hmc_app.geometry import matrix_to_quaternion_xyzw, quaternion_xyzw_to_matrix
from hmc_app.record import (
    EpisodeMeta,
    EpisodeRecorder,
    RecordingError,
    check_recording,
    read_episode,
    recording_path,
)
from hmc_app.record import schema as S
from hmc_app.session import ControlSession
from hmc_app.sim.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


def _hmc(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hmc_app.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One second of lift_bottle with a streamed command, images, events; the TickRecords seen."""
    folder = tmp_path_factory.mktemp("rec")
    session = ControlSession(Simulation("lift_bottle"), camera_every=50)
    hold = session.hold_command()
    ticks = []
    session.listeners.append(ticks.append)
    rec = EpisodeRecorder(
        "episode_a", folder=folder, meta=EpisodeMeta.from_session(session, operator="test"), chunk_seconds=0.25
    ).attach(session)
    for i in range(500):
        if i % 10 == 0:
            cmd = dataclasses.replace(hold)  # a new command object each time, as an operator streams them
            if i == 250:
                cmd = dataclasses.replace(hold, modality=3, weights=np.array([0.0, 0.5, 0.0, 0.5]))
            session.command(cmd)
        session.step()
        if i == 100:
            rec.event("mode", expert="hybrid", weights=np.array([0.0, 0.5, 0.0, 0.5]))
        if i == 300:
            rec.event("estop")
    path = rec.close(success=False, stages={"grasped": False})
    return path, ticks, rec


def test_recorded_episode_matches_the_ticks_of_the_same_run(recorded):
    path, ticks, _ = recorded
    ep = read_episode(path)
    assert ep.closed_cleanly and len(ep.state) == len(ticks) == 500
    stack = lambda f: np.array([f(r) for r in ticks])  # noqa: E731
    # What the robot reports and is sent, and the palm wrenches, are stored as float32 (as
    # SDK2 carries them): exactly the float32 of the tick's value. Times and weights exactly.
    f32 = lambda f: stack(f).astype(np.float32).astype(np.float64)  # noqa: E731
    assert np.array_equal(ep.state.time, stack(lambda r: r.state.time))
    for name in ("q", "dq", "tau", "imu_quat", "imu_gyro", "imu_acc", "motor_temperature"):
        assert np.array_equal(ep.state[name], f32(lambda r, name=name: getattr(r.state, name))), name
    for name in ("q_d", "dq_d", "kp", "kd", "tau_ff"):
        assert np.array_equal(ep.motor[name], f32(lambda r, name=name: getattr(r.motor, name))), name
    assert np.array_equal(ep.weights, stack(lambda r: r.weights))
    assert list(ep.status.mode) == [r.mode for r in ticks]
    assert np.array_equal(ep.modality, stack(lambda r: r.command.modality))
    assert np.array_equal(ep.status.tick, np.arange(500))
    est = f32(lambda r: r.palm_wrench_estimate)
    assert np.array_equal(ep.wrench_estimate.left, est[:, 0]) and np.array_equal(ep.wrench_estimate.right, est[:, 1])
    truth = f32(lambda r: r.palm_force_truth)
    assert np.array_equal(ep.force_truth.left, truth[:, 0]) and np.array_equal(ep.force_truth.right, truth[:, 1])


def test_commands_profiles_and_whole_body_are_recorded_when_they_change(recorded):
    path, ticks, _ = recorded
    ep = read_episode(path)
    assert len(ep.command) == 50  # a new command every 10 ticks
    assert list(ep.command.modality[:25]) == [1] * 25 and ep.command.modality[25] == 3
    assert np.array_equal(ep.command.weights[25], [0.0, 0.5, 0.0, 0.5])
    first = ticks[0].command
    assert np.array_equal(ep.command.q_d[0], first.targets.q_d)
    # Palm targets travel as foxglove.PosesInFrame (a quaternion per hand) since schema version 2.
    assert np.array_equal(ep.command.palm_position[0], first.targets.palm_position)
    np.testing.assert_allclose(ep.command.palm_rotation[0], first.targets.palm_rotation, atol=1e-12)
    assert ep.command.palm_rotation.shape == (50, 2, 3, 3) and ep.command.palm_position.shape == (50, 2, 3)
    # The profile values never change, so one message; the whole-body command likewise.
    assert len(ep.profiles) == 1 and len(ep.whole_body) == 1
    gains = first.profiles.gains()
    assert np.array_equal(ep.profiles["hybrid.task_frame"][0], gains["hybrid"]["task_frame"])
    assert np.array_equal(ep.profiles["position.kp"][0], gains["position"]["kp"])
    assert ep.whole_body.base_height[0] == first.whole_body.base_height
    held = ep.command.at(ep.time)  # zero-order hold onto the ticks
    assert np.array_equal(held["modality"], ep.modality)
    assert len(ep.task) == 50 and "stages.lifted" in ep.task.keys()


def test_events_and_metadata_round_trip(recorded):
    path, _, _ = recorded
    ep = read_episode(path)
    assert [e.kind for e in ep.events] == ["mode", "estop"]
    assert ep.events[0].data == {"expert": "hybrid", "weights": [0.0, 0.5, 0.0, 0.5]}
    assert ep.events[0].time == pytest.approx(0.2) and ep.events[1].time == pytest.approx(0.6)
    m = ep.meta
    assert (m["task"], m["variation"], m["seed"], m["operator"]) == ("lift_bottle", "seen", 0, "test")
    assert m["schema_version"] == S.SCHEMA_VERSION and m["software_version"] == "0.1.0"
    assert len(m["robot_sha256"]) == 64 and m["experts"] == list(EXPERTS) and len(m["joints"]) == 17
    assert ep.result is not None
    assert ep.success is False and ep.result["stages"] == {"grasped": False} and ep.result["ticks"] == 500
    assert S.EXPERTS == EXPERTS


def test_the_metadata_says_how_the_recorded_palm_wrenches_were_solved(recorded, tmp_path):
    from hmc_app.control import MetaControllerConfig

    assert read_episode(recorded[0]).meta["palm_wrench_solve"] == "joint"  # the controller's default
    session = ControlSession(Simulation("lift_bottle"), config=MetaControllerConfig(palm_wrench_solve="joint"))
    rec = EpisodeRecorder(tmp_path / "joint.mcap", meta=EpisodeMeta.from_session(session)).attach(session)
    session.command(session.hold_command())
    for _ in range(60):
        session.step()
    ep = read_episode(rec.close())
    assert ep.meta["palm_wrench_solve"] == "joint"


def test_head_camera_images_decode_back_to_what_was_rendered(recorded):
    path, ticks, rec = recorded
    ep = read_episode(path)
    rendered = [r for r in ticks if r.state.rgb is not None]
    assert len(ep.images) == len(rendered) == rec.images == 10
    img = ep.images[3]
    assert img.shape == rendered[3].state.rgb.shape and img.dtype == np.uint8
    assert np.abs(img.astype(float) - rendered[3].state.rgb).mean() < 6.0  # JPEG is lossy
    assert ep.images.times[3] == pytest.approx(rendered[3].state.time, abs=1e-6)
    assert ep.images.jpeg(0)[:2] == b"\xff\xd8"


def test_robot_hash_names_the_robot_not_the_scene():
    from hmc_app.record import robot_description_hash

    a, b = Simulation("lift_bottle", seed=0), Simulation("lift_bottle", seed=5)
    assert robot_description_hash(a.model) == robot_description_hash(b.model)


def test_record_check_reports_channels_counts_and_a_clean_close(recorded):
    path, _, _ = recorded
    result = _hmc("record", "check", str(path))
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert "closed cleanly" in out and "duration 0.998 s" in out
    for topic in S.CHANNELS:
        assert topic in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("/robot/state"))
    assert "500" in line.split() and "500.0" in line


def test_record_check_of_a_folder_checks_each_of_its_recordings(tmp_path, recorded):
    folder = tmp_path / "session"
    folder.mkdir()
    for name in ("episode_000001.mcap", "episode_000002.mcap"):
        shutil.copy(recorded[0], folder / name)
    (folder / "notes.txt").write_text("not a recording")
    result = _hmc("record", "check", str(folder))
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("closed cleanly") == 3  # two reports and the summary
    assert "episode_000001.mcap: closed cleanly" in result.stdout and "episode_000002.mcap" in result.stdout
    assert "2 recordings: 2 closed cleanly, 0 recovered, 0 unreadable" in result.stdout
    empty = tmp_path / "empty"
    empty.mkdir()
    result = _hmc("record", "check", str(empty))
    assert result.returncode == 2 and result.stderr.strip() == f"hmc: error: {empty}: folder holds no .mcap recordings"


# -- crashes -----------------------------------------------------------------------------------
def _start_crasher(path: Path) -> subprocess.Popen:
    proc = start_recorder_process(path)  # recording, 1000 ticks in
    time.sleep(1.0)  # a little more robot time, part of it in a chunk that never finishes
    return proc


@pytest.mark.parametrize("kill_writer_too", [True, False], ids=["recorder-and-writer", "recorder-only"])
def test_a_recording_killed_with_sigkill_reads_back_its_complete_chunks(tmp_path, kill_writer_too):
    path = tmp_path / "crash.mcap"
    proc = _start_crasher(path)
    if kill_writer_too:
        os.killpg(proc.pid, signal.SIGKILL)
    else:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    if not kill_writer_too:  # the writer sees its pipe close and finishes the file
        deadline = time.monotonic() + 30
        while (
            time.monotonic() < deadline and subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True).stdout
        ):
            time.sleep(0.2)
    with pytest.raises(RecordingError, match=r"crash\.mcap: truncated, the recording was not closed cleanly"):
        read_episode(path)
    ep = read_episode(path, recover=True)
    assert not ep.closed_cleanly and ep.result is None
    assert len(ep.state) >= 1000 and np.array_equal(ep.status.tick, np.arange(len(ep.state)))
    assert np.all(np.diff(ep.state.time) > 0) and ep.state.q.shape == (len(ep.state), 17)
    assert ep.meta["task"] == "lift_bottle"
    result = _hmc("record", "check", str(path))
    assert result.returncode == 1 and "NOT closed cleanly" in result.stdout and "recovered:" in result.stdout


# -- bad files ---------------------------------------------------------------------------------
def _write_mcap(path: Path, *, episode: dict | None, topics=S.REQUIRED_CHANNELS, version: str = "1") -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="hmc")
        for topic in topics:
            spec = S.CHANNELS[topic]
            sid = w.register_schema(spec.schema_name, "jsonschema", S.schema_bytes(spec))
            cid = w.register_channel(topic, "json", sid, {"schema_version": version})
            w.add_message(cid, 0, json.dumps({"time": 0.0}).encode(), 0)
        if episode is not None:
            w.add_metadata(S.EPISODE_METADATA, episode)
        w.add_metadata(S.RESULT_METADATA, {"success": "true", "stages": "{}"})
        w.finish()
    return path


def _bad_files(tmp_path: Path, recorded_path: Path) -> dict[str, tuple[Path, str]]:
    text = tmp_path / "notes.mcap"
    text.write_text("these are not the bytes you are looking for\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    cut = tmp_path / "cut.mcap"
    data = recorded_path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    ok_meta = {"schema_version": "1", "task": "x"}
    return {
        "not MCAP": (text, "notes.mcap: not an MCAP file"),
        "empty": (empty, "empty.mcap: empty file"),
        "missing": (tmp_path / "nowhere.mcap", "nowhere.mcap: no such file"),
        "truncated": (cut, "cut.mcap: truncated"),
        "missing channel": (
            _write_mcap(tmp_path / "partial.mcap", episode=ok_meta, topics=S.REQUIRED_CHANNELS[:2]),
            "partial.mcap: missing required channels /control/status",
        ),
        "unknown version": (
            _write_mcap(tmp_path / "future.mcap", episode={"schema_version": "99"}),
            "future.mcap: unknown schema version '99'",
        ),
        "foreign": (_write_mcap(tmp_path / "foreign.mcap", episode=None), "foreign.mcap: not an hmc episode recording"),
    }


def test_bad_files_give_one_clear_error_naming_the_file_and_the_problem(tmp_path, recorded):
    for case, (path, message) in _bad_files(tmp_path, recorded[0]).items():
        with pytest.raises(RecordingError) as err:
            read_episode(path)
        assert message in str(err.value), case
        assert "\n" not in str(err.value)


def test_record_check_prints_bad_files_as_one_line_each_without_tracebacks(tmp_path, recorded):
    cases = _bad_files(tmp_path, recorded[0])
    cases.pop("truncated")  # check reports it as recovered instead (below)
    result = _hmc("record", "check", *[str(p) for p, _ in cases.values()], str(recorded[0]))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == len(cases)
    for line, (_, message) in zip(lines, cases.values()):
        assert line.startswith("hmc: error: ") and message in line
    assert "closed cleanly" in result.stdout  # the good file is still reported


def test_check_reports_what_a_cut_file_recovered(tmp_path, recorded):
    path, msg = _bad_files(tmp_path, recorded[0])["truncated"]
    report = check_recording(path)
    assert not report.closed_cleanly and report.chunks >= 1
    state = next(c for c in report.channels if c.topic == S.STATE)
    assert 0 < state.messages < 500
    ep = read_episode(path, recover=True)
    assert len(ep.state) == state.messages


# -- names and lifecycle -----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["../evil", "a/b", "", ".hidden", "x" * 200, "con..x", "/etc/passwd"])
def test_recording_names_cannot_leave_the_recordings_folder(tmp_path, name):
    with pytest.raises(RecordingError, match="invalid recording name"):
        recording_path(name, tmp_path)


def test_a_plain_name_lands_in_the_folder_and_discard_deletes_it(tmp_path):
    assert recording_path("demo_01", tmp_path) == (tmp_path / "demo_01.mcap").resolve()
    rec = EpisodeRecorder("demo_01", folder=tmp_path)
    assert rec.path.exists()
    with pytest.raises(RecordingError, match="exists"):
        EpisodeRecorder("demo_01", folder=tmp_path)
    rec.discard()
    assert not rec.path.exists()


def test_record_bench_measures_the_loop_with_and_without_a_recorder():
    from hmc_app.bench.record_bench import bench_record, format_record_bench

    r = bench_record("lift_bottle", seconds=0.1, repeats=2, camera_every=0, realtime_seconds=0.5)
    assert r.ticks_per_s_without > 0 and r.ticks_per_s_with > 0 and r.bytes_per_s > 0
    # 0.2 s flat out and 0.5 s paced were recorded (about 460 kB per second of robot time)
    assert 1e5 < r.bytes_per_s < 5e6
    assert r.realtime_seconds == 0.5 and 0 < r.busy_without_us and 0 < r.busy_with_us
    text = format_record_bench(r)
    assert "overhead:" in text and "real time" in text


# -- Foxglove schemas --------------------------------------------------------------------------
# Foxglove's published JSON schemas (foxglove-sdk schemas/jsonschema/*.json), the parts the
# recorder uses; the optional message_id / lineage properties of the newest release are left out.
def _fox_time() -> dict:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
    }


_FOX_VECTOR3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": ["x", "y", "z"]}
_FOX_QUATERNION = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyzw"},
    "required": ["x", "y", "z", "w"],
}
PUBLISHED = {
    "foxglove.PosesInFrame": {
        "type": "object",
        "properties": {
            "timestamp": _fox_time(),
            "frame_id": {"type": "string"},
            "poses": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {"position": _FOX_VECTOR3, "orientation": _FOX_QUATERNION},
                    "required": ["position", "orientation"],
                },
            },
        },
        "required": ["timestamp", "frame_id", "poses"],
    },
    "foxglove.FrameTransforms": {
        "type": "object",
        "properties": {
            "transforms": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _fox_time(),
                        "parent_frame_id": {"type": "string"},
                        "child_frame_id": {"type": "string"},
                        "translation": _FOX_VECTOR3,
                        "rotation": _FOX_QUATERNION,
                    },
                    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
                },
            }
        },
        "required": ["transforms"],
    },
    "foxglove.CompressedImage": {
        "type": "object",
        "properties": {
            "timestamp": _fox_time(),
            "frame_id": {"type": "string"},
            "data": {"type": "string"},
            "format": {"type": "string"},
        },
    },
}


def _structural_errors(value, schema: dict, where: str = "$") -> list[str]:
    """A small JSON Schema check (type, properties, required, items, min/maxItems,
    minimum/maximum, additionalProperties): the keywords these schemas use. It runs even
    where the `jsonschema` package is missing."""
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    types = schema.get("type")
    if types is not None:
        ok = False
        for t in [types] if isinstance(types, str) else types:
            if t in ("number", "integer"):
                ok |= (
                    isinstance(value, (int, float))
                    and not isinstance(value, bool)
                    and (t == "number" or float(value).is_integer())
                )
            else:
                ok |= isinstance(value, kinds[t])
        if not ok:
            return [f"{where}: {value!r} is not of type {types}"]
    errors = []
    if isinstance(value, dict):
        for key in schema.get("required", []):
            if key not in value:
                errors.append(f"{where}: missing {key!r}")
        props = schema.get("properties", {})
        for key, v in value.items():
            if key in props:
                errors += _structural_errors(v, props[key], f"{where}.{key}")
            elif isinstance(schema.get("additionalProperties"), dict):
                errors += _structural_errors(v, schema["additionalProperties"], f"{where}.{key}")
            elif schema.get("additionalProperties") is False:
                errors.append(f"{where}: unexpected {key!r}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0) or len(value) > schema.get("maxItems", len(value)):
            errors.append(f"{where}: {len(value)} items")
        if "items" in schema:
            for i, v in enumerate(value):
                errors += _structural_errors(v, schema["items"], f"{where}[{i}]")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if value < schema.get("minimum", value) or value > schema.get("maximum", value):
            errors.append(f"{where}: {value} out of range")
    return errors


def _as_dict(msg) -> dict:
    """A decoded protobuf message as plain values (sub-messages as dicts, arrays as lists)."""
    out: dict = {}
    for fd, value in msg.ListFields():
        if fd.is_repeated:
            out[fd.name] = list(value)
        else:
            out[fd.name] = _as_dict(value) if fd.message_type is not None else value
    return out


def _raw_messages(path: Path) -> dict[str, tuple[str, dict, list[dict]]]:
    """topic -> (schema name, its JSON schema, messages decoded by the mcap library from the
    schema stored in the file: JSON, or protobuf by mcap's protobuf decoder from the file's
    FileDescriptorSet, as Foxglove decodes them). A protobuf channel's JSON schema is the one
    `schema` documents its fields with."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out: dict[str, tuple[str, dict, list[dict]]] = {}
    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None  # every channel of a recording has its schema
            if channel.message_encoding == "protobuf":
                assert schema.encoding == "protobuf"
                decode = decoders.get(channel.id) or decoders.setdefault(
                    channel.id, factory.decoder_for("protobuf", schema)
                )
                entry = out.setdefault(channel.topic, (schema.name, S.CHANNELS[channel.topic].schema, []))
                entry[2].append(_as_dict(decode(message.data)))
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                entry = out.setdefault(channel.topic, (schema.name, json.loads(schema.data), []))
                entry[2].append(json.loads(message.data))
    return out


def test_the_per_tick_channels_are_protobuf_that_the_mcap_library_decodes_from_the_file(recorded):
    """The 500 Hz channels and the scene are protobuf; decoded by mcap's own protobuf decoder
    from the schema stored in the file, they hold what `read_episode` returns."""
    path, _, _ = recorded
    raw, ep = _raw_messages(path), read_episode(path)
    for topic, series in (
        (S.STATE, ep.state),
        (S.MOTOR, ep.motor),
        (S.WRENCH, ep.wrench_estimate),
        (S.SCENE, ep.scene),
    ):
        assert S.CHANNELS[topic].encoding == "protobuf"
        messages = raw[topic][2]
        assert len(messages) == len(series) > 0, topic
        for name in series.keys():
            assert np.array_equal([m[name] for m in messages], series[name]), (topic, name)
    status = raw[S.STATUS][2]
    assert [m["mode"] for m in status] == list(ep.status.mode)
    assert np.array_equal([[m["weights"][e] for e in S.EXPERTS] for m in status], ep.weights)
    assert np.array_equal([m["tick"] for m in status], ep.status.tick)


def test_recorded_messages_validate_against_the_published_foxglove_schemas(recorded):
    path, _, _ = recorded
    raw = _raw_messages(path)
    for topic, name in (
        (S.PALM_TARGETS, "foxglove.PosesInFrame"),
        (S.TF, "foxglove.FrameTransforms"),
        (S.IMAGE, "foxglove.CompressedImage"),
    ):
        schema_name, stored, messages = raw[topic]
        assert schema_name == name and stored["title"] == name and messages, topic
        for msg in messages:
            assert _structural_errors(msg, PUBLISHED[name]) == [], topic
            assert _structural_errors(msg, stored) == [], topic
    # Every other channel's messages fit the schema stored beside them as well.
    for topic, (_, stored, messages) in raw.items():
        for msg in messages[:60]:
            assert _structural_errors(msg, stored) == [], topic
    jsonschema = pytest.importorskip("jsonschema")
    for schema_name, stored, messages in raw.values():
        checks = [jsonschema.Draft202012Validator(stored)]
        if schema_name in PUBLISHED:
            checks.append(jsonschema.Draft202012Validator(PUBLISHED[schema_name]))
        for msg in messages[:60]:
            for v in checks:
                v.validate(msg)


def test_palm_targets_are_the_commanded_poses_and_tf_the_imu_orientation(recorded):
    path, ticks, _ = recorded
    raw = _raw_messages(path)
    _, _, poses = raw[S.PALM_TARGETS]
    commands = [r.command for i, r in enumerate(ticks) if i % 10 == 0]
    assert len(poses) == len(commands) == 50
    start_ns = read_episode(path).meta["start_time_ns"]
    for msg, cmd in zip(poses, commands):
        assert msg["frame_id"] == "pelvis" and len(msg["poses"]) == 2
        for h, pose in enumerate(msg["poses"]):
            p, q = pose["position"], pose["orientation"]
            assert [p["x"], p["y"], p["z"]] == list(cmd.targets.palm_position[h])
            quat = np.array([q["x"], q["y"], q["z"], q["w"]])
            assert abs(np.linalg.norm(quat) - 1) < 1e-12 and quat[3] >= 0
            np.testing.assert_allclose(quaternion_xyzw_to_matrix(quat), cmd.targets.palm_rotation[h], atol=1e-12)
        ns = msg["timestamp"]["sec"] * 1_000_000_000 + msg["timestamp"]["nsec"]
        assert ns == start_ns + round(msg["time"] * 1e9)  # the MCAP log time, as for images
    _, _, tfs = raw[S.TF]
    assert len(tfs) == 50  # every 10th of 500 ticks
    by_tick = {int(r.tick): r for r in ticks}
    for k, msg in enumerate(tfs):
        (tf,) = msg["transforms"]
        assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "pelvis")
        w, x, y, z = by_tick[10 * k].state.imu_quat
        assert [tf["rotation"][c] for c in "xyzw"] == [x, y, z, w] and msg["time"] == by_tick[10 * k].state.time


def test_quaternion_conversion_round_trips_every_branch():
    rng = np.random.default_rng(0)
    mats = [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for _ in range(200):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        mats.append(q * np.sign(np.linalg.det(q)))
    for r in mats:
        quat = np.array(matrix_to_quaternion_xyzw(r))
        assert quat[3] >= 0 and abs(np.linalg.norm(quat) - 1) < 1e-12
        np.testing.assert_allclose(quaternion_xyzw_to_matrix(quat), r, atol=1e-12)


def _write_v1_episode(path: Path, palm_position, palm_rotation) -> Path:
    """A minimal version-1 file: palm targets as plain arrays inside hmc.OperatorCommand."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="hmc")
        for topic in S.REQUIRED_CHANNELS + (S.COMMAND,):
            spec = S.CHANNELS[topic]
            sid = w.register_schema(spec.schema_name, "jsonschema", S.schema_bytes(spec))
            cid = w.register_channel(topic, "json", sid, {"schema_version": "1"})
            msg: dict[str, Any] = {"time": 0.0}
            if topic == S.COMMAND:
                msg.update(
                    modality=0,
                    modality_name="position",
                    weights=dict(zip(EXPERTS, [1.0, 0, 0, 0])),
                    q_d=[0.0] * 17,
                    dq_d=[0.0] * 17,
                    palm_position=palm_position,
                    palm_rotation=palm_rotation,
                    palm_velocity=[[0.0] * 6] * 2,
                )
            w.add_message(cid, 0, json.dumps(msg).encode(), 0)
        w.add_metadata(S.EPISODE_METADATA, {"schema_version": "1", "task": "x"})
        w.add_metadata(S.RESULT_METADATA, {"success": "true", "stages": "{}"})
        w.finish()
    return path


def test_version_1_recordings_still_read_with_their_palm_targets(tmp_path):
    rot = [np.eye(3).tolist(), [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]
    ep = read_episode(_write_v1_episode(tmp_path / "old.mcap", [[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]], rot))
    assert ep.meta["schema_version"] == 1
    assert np.array_equal(ep.command.palm_position[0], [[0.3, 0.2, 0.1], [0.3, -0.2, 0.1]])
    assert np.array_equal(ep.command.palm_rotation[0], rot)


def test_a_version_2_file_whose_commands_lack_palm_targets_is_one_clear_error(tmp_path, recorded):
    src = _raw_messages(recorded[0])
    path = tmp_path / "nopose.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="hmc")
        for topic in S.REQUIRED_CHANNELS + (S.COMMAND,):
            spec = S.CHANNELS[topic]
            cid = w.register_channel(
                topic,
                "json",
                w.register_schema(spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()),
                {"schema_version": "2"},
            )
            w.add_message(cid, 0, json.dumps(src[topic][2][0]).encode(), 0)
        w.add_metadata(S.EPISODE_METADATA, {"schema_version": "2", "task": "x"})
        w.add_metadata(S.RESULT_METADATA, {"success": "true", "stages": "{}"})
        w.finish()
    with pytest.raises(
        RecordingError,
        match=r"nopose\.mcap: 0 messages on /operator/palm_targets for 1 on "
        r"/operator/command",
    ) as err:
        read_episode(path)
    assert "\n" not in str(err.value)


def test_reader_reads_a_null_number_as_nan():
    """JSON has no NaN: the writer (orjson) stores a NaN or infinite number as null, and the
    reader gives NaN back in a float column, not an object column."""
    from hmc_app.record.episode_reader import _series

    s = _series(
        Path("x.mcap"), "/task/status", [b'{"time":0.0,"metrics":{"d":1.5}}', b'{"time":0.1,"metrics":{"d":null}}']
    )
    d = s.fields["metrics.d"]
    assert d.dtype == float and d[0] == 1.5 and np.isnan(d[1])


def test_the_chunk_reader_cuts_the_same_records_as_the_mcap_library(recorded):
    """Every chunk of a real recording: the scan's own message cutting gives the records the
    mcap library's `breakup_chunk` gives; a damaged chunk fails its CRC."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    from hmc_app.record.mcap_scan import READ_ERRORS, _chunk_records

    path, _, _ = recorded
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks
    total = 0
    for chunk in chunks:
        (records, messages), theirs = _chunk_records(chunk), breakup_chunk(chunk, validate_crc=True)
        assert records == [r for r in theirs if not isinstance(r, Message)]
        for cid in {r.channel_id for r in theirs if isinstance(r, Message)} | set(messages):
            mine = [m for m in theirs if isinstance(m, Message) and m.channel_id == cid]
            assert messages[cid].log_time == [m.log_time for m in mine]
            assert messages[cid].data == [m.data for m in mine]
            total += len(mine)
    assert total > 2500  # 500 ticks of five channels, and more
    bad = chunks[0]
    damaged = bytearray(bad.data)
    damaged[len(damaged) // 2] ^= 0xFF
    with pytest.raises(READ_ERRORS):
        _chunk_records(dataclasses.replace(bad, data=bytes(damaged)))


def test_reader_fields_keep_their_types_on_the_columnar_path():
    """Flat messages of one shape take the fast path: floats, ints, strings and bools keep
    their types, a null in an array is NaN, and a field missing from one message is NaN."""
    from hmc_app.record.episode_reader import _series

    flat = [b'{"time":0.0,"tick":0,"mode":"active","q":[1.0,2.0],"ok":true}']
    flat.append(b'{"time":0.002,"tick":1,"mode":"damping","q":[3.0,null],"ok":false}')
    s = _series(Path("x.mcap"), "/t", flat)
    assert s.fields["time"].dtype == float and s.fields["tick"].dtype.kind == "i"
    assert s.fields["mode"].tolist() == ["active", "damping"] and s.fields["ok"].tolist() == [True, False]
    q = s.fields["q"]
    assert q.dtype == float and q.shape == (2, 2) and q[1, 0] == 3.0 and np.isnan(q[1, 1])
    ragged = _series(Path("x.mcap"), "/t", [b'{"time":0.0,"a":1.0}', b'{"time":0.1}'])
    assert np.isnan(ragged.fields["a"][1])
    with pytest.raises(RecordingError, match="changes shape between messages"):
        _series(Path("x.mcap"), "/t", [b'{"time":0.0,"q":[1.0]}', b'{"time":0.1,"q":[1.0,2.0]}'])


def test_a_protobuf_channel_decodes_at_once_and_names_a_message_that_does_not_fit():
    """The batch decode of a channel gives each message's values; a message whose array
    changes length, one that lacks a field and one that is not protobuf are named."""
    from hmc_app.record.protobuf_schema import decode_channel, message_class

    wrench = message_class("PalmWrenches")
    good = [wrench(time=0.002 * i, left=[float(i)] * 6, right=[-float(i)] * 6).SerializeToString() for i in range(5)]
    fields = decode_channel("hmc.PalmWrenches", good)
    assert np.array_equal(fields["time"], 0.002 * np.arange(5))
    assert fields["left"].shape == (5, 6) and np.array_equal(fields["right"][:, 0], -np.arange(5.0))
    status = message_class("ControlStatus")
    blend = message_class("BlendWeights")
    weights = [dict(position=1.0 - i / 4, joint_impedance=0.0, cartesian_impedance=0.0, hybrid=i / 4) for i in range(5)]
    rows = [status(time=0.0, tick=i, weights=blend(**weights[i]), mode="active", modality=i % 2) for i in range(5)]
    rows = [r.SerializeToString() for r in rows]
    blend_fields = decode_channel("ControlStatus", rows)
    assert np.array_equal(blend_fields["weights"][:, 3], np.arange(5) / 4) and blend_fields["weights"][:, 1].sum() == 0
    assert list(blend_fields["mode"]) == ["active"] * 5 and np.array_equal(blend_fields["modality"], [0, 1, 0, 1, 0])
    unset = status(time=0.0, tick=5, weights=blend(position=1.0), mode="active", modality=0).SerializeToString()
    with pytest.raises(ValueError, match="message 5 has no weights.joint_impedance"):
        decode_channel("ControlStatus", rows + [unset])
    longer = wrench(time=1.0, left=[0.0] * 7, right=[0.0] * 6).SerializeToString()
    with pytest.raises(ValueError, match=r"field 'left' changes length at message 5 \(6 -> 7\)"):
        decode_channel("PalmWrenches", good + [longer])
    with pytest.raises(ValueError, match="message 2 has no time"):
        decode_channel("PalmWrenches", good[:2] + [wrench(left=[0.0] * 6, right=[0.0] * 6).SerializeToString()])
    with pytest.raises(ValueError, match="message 1 is not a valid hmc.PalmWrenches"):
        decode_channel("PalmWrenches", good[:1] + [b"\xff\xff\xff"])


def test_a_version_2_file_with_every_channel_json_reads_as_the_version_3_file(tmp_path, recorded):
    """Older recordings still read: the same episode written as schema version 2 wrote it
    (every channel JSON with its JSON schema) reads into the same Episode as the protobuf
    file, field for field."""
    from mcap.reader import make_reader

    src = recorded[0]
    decoded = _raw_messages(src)
    path = tmp_path / "v2.mcap"
    with open(src, "rb") as f, open(path, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start(profile="hmc")
        ids = {}
        for topic in decoded:
            spec = S.CHANNELS[topic]
            sid = w.register_schema(spec.schema_name, "jsonschema", json.dumps(spec.schema).encode())
            ids[topic] = w.register_channel(topic, "json", sid, {"schema_version": "2"})
        index = {t: 0 for t in decoded}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            body = decoded[channel.topic][2][index[channel.topic]]
            index[channel.topic] += 1
            w.add_message(ids[channel.topic], message.log_time, json.dumps(body).encode(), message.publish_time)
        for md in reader.iter_metadata():
            w.add_metadata(
                md.name, dict(md.metadata, schema_version="2") if md.name == S.EPISODE_METADATA else md.metadata
            )
        w.finish()
    new, old = read_episode(src), read_episode(path)
    assert old.meta["schema_version"] == 2 and new.meta["schema_version"] == S.SCHEMA_VERSION == 3
    for name in (
        "state",
        "motor",
        "status",
        "wrench_estimate",
        "force_truth",
        "scene",
        "command",
        "task",
        "whole_body",
    ):
        a, b = getattr(new, name), getattr(old, name)
        assert sorted(a.keys()) == sorted(b.keys()), name
        for k in a.keys():
            assert a[k].shape == b[k].shape and a[k].dtype.kind == b[k].dtype.kind, (name, k)
            assert np.array_equal(a[k], b[k]), (name, k)
    assert len(old.images) == len(new.images) and old.images.jpeg(0) == new.images.jpeg(0)
    assert old.events == new.events
