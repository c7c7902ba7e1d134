"""The recorder's faults in `hmc bench faults` (area "files"), injected into real recordings.

* the page's writer process is killed mid-episode;
* the disk fills while the page records: the writer process's file-size limit
  (RLIMIT_FSIZE, set on the running process with prlimit) is put `DISK_LEFT` bytes above
  what it has written, so its next writes fail (EFBIG) as they do on a full disk (ENOSPC);
* a real full disk: the page records into a size-limited filesystem (a tmpfs of
  `TMPFS_BYTES`, mounted for the fault) until it is full (ENOSPC); where this process may
  not mount one (not root), the row is left out and `tmpfs_missing` says why;
* the recording process itself is killed with SIGKILL (its writer lives on and finishes
  the file);
* a recording of another schema version is read by `hmc record check`, `hmc data build`
  and `hmc replay`.

The promises: the page's simulation runs on and its Record tab says what happened; every
chunk completed before the fault reads back (`hmc record check` says the file was not
closed cleanly and what it recovered); what is lost is the chunk being written (and, for a
full disk, what the page recorded until it heard: the next chunk at most) and everything
after the fault; a
recording this hmc_app cannot read is a one-line error and stays as it was.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hmc_app.bench.fault_result import FaultResult, file_fault

__all__ = [
    "recorder_faults",
    "record_until_killed",
    "start_recorder_process",
    "tmpfs_missing",
    "DISK_LEFT",
    "TMPFS_BYTES",
]

#: Bytes the writer may still write once the disk "fills" (about a third of a second of
#: the page's recording).
DISK_LEFT = 64 * 1024
#: Size of the filesystem the page fills [bytes]: a few seconds of the page's recording.
TMPFS_BYTES = 1024 * 1024
_BEFORE = 1.0  # robot seconds recorded before the fault [s]
_PAGE_CHUNK = 0.5  # the page's chunk length [s] (EpisodeRecorder's default chunk_seconds)


def _page_recording(name: str, folder: str):
    from hmc_app.teleop.engine import TeleopEngine
    from hmc_app.teleop.recording import RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=False)
    rc = RecordingControl(engine, folder=folder)
    rc.start(name)
    engine.advance(_BEFORE)
    return engine, rc


def _writer_dies(repeats: int) -> FaultResult:
    """The page's recorder loses its writer process mid-recording (killed: a crashed
    encoder): the simulation runs on, the recording stops with a message, and the ticks
    already written read back."""
    from hmc_app.record import check_recording

    ok, outcome, lost = True, "", "nothing"
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            engine, rc = _page_recording("writer_dies", tmp)
            rec = rc.recorder
            assert rec is not None
            os.kill(rec.writer_pid, signal.SIGKILL)
            while _alive(rec.writer_pid):
                time.sleep(0.01)
            runs, why = _runs_on(engine)
            saved = rc.last_path
            good = runs and not rc.recording and rc.failure is not None and saved is not None
            outcome = why
            if good and saved is not None:
                report = check_recording(saved)
                seconds = report.duration
                outcome = f"simulation ran on; recording stopped ({_reason(rc.failure)}); {seconds:.1f} s readable"
                lost = f"{_BEFORE - seconds:.1f} s of the {_BEFORE:.0f} s recorded before (the writer's open chunk) and all after"
                good = not report.closed_cleanly and seconds > 0.4
            ok = ok and good
    return FaultResult("files", "the page's recorder loses its writer process mid-episode", repeats, outcome, ok, lost)


def _reason(failure: str | None) -> str:
    """The page's failure message without the file's (temporary) path."""
    return str(failure).split("recording failed: ", 1)[-1][:80]


def _alive(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _runs_on(engine, seconds: float = 2.0) -> tuple[bool, str]:
    """Advance the page's simulation `seconds`: did it run through?"""
    t0 = engine.sim.time
    try:
        engine.advance(seconds)
    except Exception as exc:  # the fault stopped the simulation: the promise is broken
        return False, f"the simulation stopped: {type(exc).__name__}: {exc}"
    return engine.sim.time > t0 + seconds - 0.1, ""


def _until_full(engine, rc, patience: float) -> tuple[bool, str, float | None]:
    """Advance the page until its recording stops (at most `patience` robot seconds [s]),
    then check the promise: the simulation runs on, the Record tab says the disk is full,
    the file's complete chunks read back and at most two chunks are lost (the one being
    written and what the page recorded until it heard). (held, outcome, seconds lost)."""
    from hmc_app.record import check_recording

    rec = rc.recorder
    assert rec is not None
    t0 = engine.sim.time
    while rc.recording and engine.sim.time < t0 + patience:
        engine.advance(0.1)
    t_full = engine.sim.time
    runs, why = _runs_on(engine)
    stopped = runs and not rc.recording and rc.failure is not None and "disk is full" in rc.failure
    if not stopped or rc.last_path is None:
        return False, why or f"recording still on after {patience:.0f} s (failure: {rc.failure})", None
    while _alive(rec.writer_pid):
        time.sleep(0.01)
    report = check_recording(rc.last_path)
    lost = t_full - report.duration
    held = not report.closed_cleanly and report.duration > 0.4 and lost <= 2 * _PAGE_CHUNK + 0.1
    outcome = (
        f"simulation ran on; recording stopped ({_reason(rc.failure)}); "
        f"{report.duration:.1f} s of {t_full:.1f} s readable, {report.chunks} chunks"
    )
    return held, outcome, lost


def _lost(lost_s: list[float], chunk: str) -> str:
    """The data-lost cell of a full disk's row."""
    if not lost_s:
        return "see the outcome"
    return (
        f"{max(lost_s):.2f} s at most: the chunk {chunk} and what was recorded until the page heard "
        f"(at most {2 * _PAGE_CHUNK:.1f} s), and all after"
    )


def _disk_full(repeats: int) -> FaultResult:
    """The disk fills while the page records: the writer's writes fail. The recording
    stops saying the disk is full, the simulation runs on, the chunks completed before the
    disk filled read back."""
    import resource

    ok, outcome, lost_s = True, "", []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            engine, rc = _page_recording("disk_full", tmp)
            rec, path = rc.recorder, rc.path
            assert rec is not None and path is not None
            size = path.stat().st_size
            resource.prlimit(rec.writer_pid, resource.RLIMIT_FSIZE, (size + DISK_LEFT, size + DISK_LEFT))
            good, outcome, lost = _until_full(engine, rc, 10.0)
            lost_s += [] if lost is None else [lost]
            ok = ok and good
    fault = f"the disk fills while the page records (the writer's writes fail {DISK_LEFT // 1024} kB later)"
    return FaultResult("files", fault, repeats, outcome, ok, _lost(lost_s, "being written when the disk filled"))


def _mount_tmpfs(folder: str, size: int) -> str:
    """Mount a tmpfs of `size` bytes on `folder`; '' when mounted, else why not."""
    try:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size},mode=0700", "tmpfs", folder],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cannot run mount ({exc})"
    return "" if r.returncode == 0 else f"mount failed: {(r.stderr or r.stdout).strip()[:120]}"


def tmpfs_missing() -> str:
    """Why a size-limited filesystem cannot be mounted here ('' when it can)."""
    with tempfile.TemporaryDirectory() as tmp:
        why = _mount_tmpfs(tmp, 64 * 1024)
        if not why:
            subprocess.run(["umount", tmp], capture_output=True, timeout=30)
        return why


def _disk_full_mounted(repeats: int) -> FaultResult | None:
    """The page records into a tmpfs of `TMPFS_BYTES` until it is full: the recording stops
    saying the disk is full, the simulation runs on, the chunks completed before read back.
    None where no tmpfs can be mounted."""
    ok, outcome, lost_s = True, "", []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            if _mount_tmpfs(tmp, TMPFS_BYTES):
                return None
            try:
                engine, rc = _page_recording("disk_full_tmpfs", tmp)
                good, outcome, lost = _until_full(engine, rc, 30.0)
                lost_s += [] if lost is None else [lost]
                ok = ok and good
            finally:
                subprocess.run(["umount", "-l", tmp], capture_output=True, timeout=30)
    fault = f"the disk is really full: the page records into a {TMPFS_BYTES // 1024} kB tmpfs until no byte is left"
    return FaultResult("files", fault, repeats, outcome, ok, _lost(lost_s, "that did not fit"))


def record_until_killed(path: str, chunk_seconds: float = 0.2) -> None:
    """Record the bottle scene's session to `path` until killed, printing "recording" after
    1000 ticks and the robot time [s] every 50 ticks (what the killer reads to know what was
    recorded). Runs as ``python -c`` in its own process."""
    import copy

    from hmc_app.record import EpisodeMeta, EpisodeRecorder
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    s = ControlSession(Simulation("lift_bottle"))
    cmd = s.hold_command()
    EpisodeRecorder(path, meta=EpisodeMeta.from_session(s), chunk_seconds=chunk_seconds).attach(s)
    i = 0
    while True:
        if i % 10 == 0:  # a new command at 50 Hz, as the page and the scripted experts send them
            s.command(copy.copy(cmd))
        s.step()
        i += 1
        if i == 1000:
            print("recording", flush=True)
        if i > 1000 and i % 50 == 0:
            print(f"{s.sim.time:.3f}", flush=True)


def start_recorder_process(path: Path, *, chunk_seconds: float = 0.2) -> subprocess.Popen:
    """A process running `record_until_killed(path)` in its own session, once it records."""
    code = f"from hmc_app.bench.recorder_faults import record_until_killed; record_until_killed({str(path)!r}, {chunk_seconds!r})"
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=root, start_new_session=True
    )
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "recording":
        proc.kill()
        raise RuntimeError("the recording process did not start")
    return proc


def _process_killed(repeats: int) -> FaultResult:
    """The recording process is killed with SIGKILL (the page or `hmc demos` dies): its
    writer sees the pipe close and finishes the file; at most the last chunk is lost."""
    from hmc_app.record import check_recording

    chunk = 0.2
    ok, lost_s, outcome = True, [], ""
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "killed.mcap"
            proc = start_recorder_process(path, chunk_seconds=chunk)
            assert proc.stdout is not None
            last = 0.0
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                last = float(proc.stdout.readline() or last)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and _session_alive(proc.pid):
                time.sleep(0.1)
            report = check_recording(path)
            lost = last - report.duration
            lost_s.append(lost)
            good = not report.closed_cleanly and report.duration > 0.5 and lost <= chunk + 0.1 + 0.1
            ok = ok and good
            outcome = f"{report.duration:.2f} s of {last:.2f} s readable, {report.chunks} chunks; record check: not closed cleanly"
    lost = f"{max(lost_s):.2f} s at most (the last chunk, {chunk} s, and one block)" if lost_s else "-"
    return FaultResult("files", "the recording process killed with SIGKILL", repeats, outcome, ok, lost)


def _session_alive(sid: int) -> bool:
    r = subprocess.run(["pgrep", "-s", str(sid)], capture_output=True)
    return bool(r.stdout.strip())


# -- another schema version -------------------------------------------------------------------
def _recording(tmp: Path) -> Path:
    from hmc_app.demos.demos import run_episode

    r = run_episode("lift_bottle", "position", "seen", 0, out=tmp / "rec", max_time=0.4, camera_every=25)
    assert r.path is not None
    return Path(r.path)


def _rewritten(src: Path, dst: Path, version: str) -> Path:
    """`src` copied to `dst` record by record with its episode's and channels' schema
    version set to `version` (what another hmc_app would have written)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from hmc_app.record import schema as S

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(g)
        header = reader.get_header()
        w.start(profile=header.profile, library=header.library)
        sids = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        cids = {}
        for cid, ch in summary.channels.items():
            md = dict(ch.metadata)
            if "schema_version" in md:
                md["schema_version"] = version
            cids[cid] = w.register_channel(ch.topic, ch.message_encoding, sids[ch.schema_id], md)
        for _, ch, m in reader.iter_messages(log_time_order=False):
            w.add_message(cids[ch.id], m.log_time, m.data, m.publish_time)
        for md in reader.iter_metadata():
            data = dict(md.metadata)
            if md.name == S.EPISODE_METADATA:
                data["schema_version"] = version
            w.add_metadata(md.name, data)
        w.finish()
    return dst


def _other_version(version: str):
    def make(tmp: Path) -> Path:
        path = _recording(tmp)
        out = tmp / "other" / path.name
        out.parent.mkdir()
        _rewritten(path, out, version)
        path.unlink()
        return out.parent

    return make


def _check(folder: Path) -> object:
    from hmc_app.record import check_recording

    return [check_recording(p) for p in sorted(folder.glob("*.mcap"))]


def _build(folder: Path) -> object:
    from hmc_app.dataset.build import build_dataset

    return build_dataset(sorted(folder.glob("*.mcap")), folder.parent / "ds", image_size=16)


def _replay(folder: Path) -> object:
    from hmc_app.record import read_episode

    return [read_episode(p, recover=True) for p in sorted(folder.glob("*.mcap"))]


def recorder_faults(repeats: int) -> list[FaultResult]:
    """The recorder's rows of the campaign."""
    out = [_writer_dies(repeats), _disk_full(repeats)]
    mounted = _disk_full_mounted(repeats)
    if mounted is not None:
        out.append(mounted)
    out.append(_process_killed(repeats))
    for version, when in (("0", "an older"), ("99", "a newer")):
        for what, load in (("hmc record check", _check), ("hmc data build", _build), ("hmc replay", _replay)):
            fault = f"{when} schema version ({version}) read by {what}"
            out.append(file_fault(fault, _other_version(version), load, repeats))
    return out
