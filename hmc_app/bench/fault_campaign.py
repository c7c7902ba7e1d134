"""`hmc bench faults`: faults injected for real, each outcome measured, as a table.

Every fault is injected `repeats` times into the real parts (the simulator, the
HMC-Controller, checkpoints and datasets on disk, a listening port), and the outcome is
checked against what the app promises:

* control: a NaN, +inf, -inf or 1e9 in each entry group of every field of an operator
  command (targets, every expert's profile, the blend weights, the lower-body command):
  either the command is refused when it is made (`HmcError`), or the controller takes it
  and every motor command that follows is finite, within the motors' torque limits and
  within the torque rate limit; commands that stop: damping within the watchdog's 0.5 s,
  and a resumption without a torque step over the rate limit;
* files: truncated, non-safetensors and wrong-model checkpoints, datasets with an array
  missing or of the wrong shape: a one-line `HmcError`, the file untouched;
* server: a second server on a port in use: a one-line error;
* page: a raw websocket client (the bytes a browser sends) puts wrong types, NaN, ±inf,
  ±1e12, 100 kB strings and paths into every input of the page, floods a slider and sends
  undecodable bytes: the server stays up, the simulation runs, the operator state stays
  finite and the motor commands within their limits.

`FaultResult.ok` is whether the promise held in every injection; the table says what
happened. The suite runs the campaign with one repeat (tests/faults); a longer setting is
`hmc bench faults --repeats N`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FaultResult", "run_campaign", "format_campaign", "BAD_VALUES", "AREAS"]

#: The values put into a command field.
BAD_VALUES = (float("nan"), float("inf"), float("-inf"), 1e9)
#: The campaign's areas, in the table's order.
AREAS = ("control", "files", "server", "page")
_TICKS_AFTER = 40  # control ticks stepped after each injected command (80 ms)


@dataclass(frozen=True)
class FaultResult:
    """area; fault: what was injected; injections: how many times; outcome: what happened
    (counts per outcome kind); ok: the promise held every time; data_lost: what was lost."""

    area: str
    fault: str
    injections: int
    outcome: str
    ok: bool
    data_lost: str = "nothing"


# -- control ------------------------------------------------------------------------------------
def _replaced(obj, path: tuple[str, ...], bad: float):
    """A copy of dataclass `obj` with the first entry of the field at `path` set to `bad`,
    made through the dataclass constructors (their checks run, as for any caller)."""
    name, rest = path[0], path[1:]
    value = getattr(obj, name)
    if rest:
        return dataclasses.replace(obj, **{name: _replaced(value, rest, bad)})
    if isinstance(value, np.ndarray):
        new = np.array(value, dtype=float, copy=True)
        new.flat[0] = bad
    else:
        new = bad
    return dataclasses.replace(obj, **{name: new})


def _fields(obj, prefix: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    """Paths of every numeric field (arrays and floats) of a nest of dataclasses."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from _fields(value, (*prefix, f.name))
        elif isinstance(value, np.ndarray | float) and not isinstance(value, bool):
            yield (*prefix, f.name)


class _Watch:
    """Checks every tick's motor command: finite, within the torque limits, and the
    controller's output torque changing by at most the rate limit per tick."""

    def __init__(self, session) -> None:
        from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS, torque_limits

        self.limits = torque_limits(UPPER_BODY_JOINTS)
        self.step = session.controller.config.torque_rate_limit * session.sim.control_dt
        self.last: np.ndarray | None = None
        self.violations: list[str] = []

    def check(self, rec) -> None:
        m, st = rec.motor, rec.state
        parts = (m.q_d, m.dq_d, m.kp, m.kd, m.tau_ff)
        if not all(np.isfinite(p).all() for p in parts):
            self.violations.append("non-finite motor command")
            return
        tau = m.tau_ff + m.kp * (m.q_d - st.q) + m.kd * (m.dq_d - st.dq)
        if (np.abs(tau) > self.limits * (1 + 1e-9) + 1e-9).any():
            self.violations.append(f"torque over the limit ({np.abs(tau).max():.1f} N m)")
        if self.last is not None and np.abs(m.tau_ff - self.last).max() > self.step * (1 + 1e-6) + 1e-9:
            self.violations.append(f"torque step {np.abs(m.tau_ff - self.last).max():.2f} N m in one tick")
        self.last = m.tau_ff.copy()


def _control_session():
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    session = ControlSession(Simulation("lift_bottle", seed=0))
    session.command(session.hold_command())
    for _ in range(50):
        session.step()
    return session


def _command_faults(repeats: int) -> list[FaultResult]:
    from hmc_app.errors import HmcError

    session = _control_session()
    watch = _Watch(session)
    hold = session.hold_command()
    groups: dict[str, list[tuple[str, ...]]] = {}
    for path in _fields(hold):
        groups.setdefault(path[0] if path[0] != "profiles" else f"profiles.{path[1]}", []).append(path)
    results = []
    for group, paths in groups.items():
        refused = taken = 0
        for _ in range(repeats):
            for path in paths:
                for bad in BAD_VALUES:
                    try:
                        cmd = _replaced(hold, path, bad)
                    except HmcError:
                        refused += 1
                        continue
                    except (ValueError, TypeError) as exc:  # not a typed refusal: a fault of the app
                        watch.violations.append(f"{'.'.join(path)}={bad}: {type(exc).__name__}")
                        continue
                    taken += 1
                    session.command(cmd)
                    for _ in range(_TICKS_AFTER):
                        watch.check(session.step())
                    session.command(session.hold_command())  # back to a good command
                    for _ in range(_TICKS_AFTER):
                        watch.check(session.step())
        n = refused + taken
        outcome = f"{refused} refused when made, {taken} taken: every motor command finite, within limits and rate"
        ok = not watch.violations
        if not ok:
            outcome = f"{len(watch.violations)} violations, first: {watch.violations[0]}"
            watch.violations.clear()
        fields = ", ".join(".".join(p[1:] if group.startswith("profiles") else p) for p in paths)
        results.append(FaultResult("control", f"NaN, ±inf, 1e9 in {group} ({fields})", n, outcome, ok))
    results.append(_silence(session, watch, repeats))
    results += _policy_faults(repeats)
    return results


def _policy_faults(repeats: int) -> list[FaultResult]:
    """A policy whose actions are NaN or overflow, on the page (policy mode) and in a seeded
    trial: the page stops the policy and holds the robot, the loop runs on; a trial ends as
    a failure with the reason; no motor command breaks a torque promise."""
    from hmc_app.policy.bench import broken_checkpoint
    from hmc_app.policy.checkpoint import load_policy
    from hmc_app.policy.rollout import run_rollout
    from hmc_app.teleop.engine import TeleopEngine

    out = []
    for how in ("nan", "huge"):
        page, trial = [], []
        violations: list[str] = []
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                ckpt = broken_checkpoint(Path(tmp) / how, how)
                engine = TeleopEngine("lift_bottle", realtime=False)
                watch = _Watch(engine.session)
                engine.session.listeners.append(watch.check)
                engine.advance(0.1)
                engine.start_policy(ckpt)
                engine.advance(0.6)
                page.append(
                    engine.policy is None and engine.runner.error is None and "refused" in str(engine.last_error)
                )
                violations += watch.violations
                r = run_rollout(load_policy(ckpt), "lift_bottle", seed=0, max_seconds=0.6)
                trial.append(not r.success and str(r.failure).startswith("policy action refused"))
        ok = all(page) and all(trial) and not violations
        outcome = (
            "page: the policy stopped with the reason shown, the operator holds the robot, the loop runs on; "
            "trial: a failure 'policy action refused'; every motor command within limits and rate"
            if ok
            else f"page ok {sum(page)}/{len(page)}, trial ok {sum(trial)}/{len(trial)}; {violations[:1]}"
        )
        what = "a policy emitting NaN (NaN weights)" if how == "nan" else "a policy emitting overflow (weights x 1e6)"
        out.append(FaultResult("control", what, 2 * repeats, outcome, ok))
    return out


def _silence(session, watch: _Watch, repeats: int) -> FaultResult:
    """Commands stop: the watchdog damps within its timeout; a new command resumes with no
    torque step over the rate limit."""
    timeout = session.controller.config.watchdog_timeout
    late = []
    for _ in range(repeats):
        session.command(session.hold_command())
        watch.check(session.step())
        t0 = session.sim.time
        damped_at = None
        while session.sim.time - t0 < timeout + 0.3:
            rec = session.step()  # no new command: the operator went silent
            watch.check(rec)
            if damped_at is None and rec.mode.startswith("damping"):
                damped_at = session.sim.time - t0
        late.append(damped_at)
        session.command(session.hold_command())
        for _ in range(2 * _TICKS_AFTER):
            watch.check(session.step())
    ok = all(d is not None and d <= timeout + 2 * session.sim.control_dt for d in late) and not watch.violations
    when = ", ".join("never" if d is None else f"{d:.3f} s" for d in late)
    outcome = f"damping after {when}; resumed without a step over the rate limit" if ok else "see violations"
    if watch.violations:
        outcome = f"{watch.violations[0]}"
    return FaultResult("control", "operator commands stop (watchdog), then resume", repeats, outcome, ok)


# -- files --------------------------------------------------------------------------------------
def _digest(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _file_fault(name: str, make: Callable[[Path], Path], load: Callable[[Path], object], repeats: int) -> FaultResult:
    from hmc_app.errors import HmcError

    outcomes = []
    ok = True
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            target = make(Path(tmp))
            before = _digest(target)
            try:
                load(target)
                outcomes.append("loaded without an error")
                ok = False
            except HmcError as exc:
                text = str(exc)
                if "\n" in text:
                    ok = False
                outcomes.append(text)
            except Exception as exc:  # an untyped error: a traceback for a user
                outcomes.append(f"{type(exc).__name__}: {exc}")
                ok = False
            if _digest(target) != before:
                ok = False
                outcomes.append("the file changed")
    first = outcomes[0] if outcomes else "-"
    return FaultResult("files", name, repeats, f"one-line error: {first[:110]}" if ok else first[:150], ok)


def _checkpoint(tmp: Path) -> Path:
    from hmc_app.policy.bench import _config
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy

    return Path(save_checkpoint(tmp / "ckpt", HMCPolicy(_config("tiny", 32, 4)), meta={"stage": "test", "step": 0}))


def _truncated(tmp: Path) -> Path:
    ckpt = _checkpoint(tmp)
    f = ckpt / "model.safetensors"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return ckpt


def _not_safetensors(tmp: Path) -> Path:
    ckpt = _checkpoint(tmp)
    (ckpt / "model.safetensors").write_bytes(b"PK\x03\x04 this is a zip, not safetensors" * 10)
    return ckpt


def _other_model(tmp: Path) -> Path:
    from hmc_app.policy.bench import _config
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy

    ckpt = _checkpoint(tmp)
    other = Path(save_checkpoint(tmp / "other", HMCPolicy(_config("cpu", 32, 4)), meta={"stage": "test", "step": 0}))
    shutil.copy(other / "model.safetensors", ckpt / "model.safetensors")  # weights of another model
    return ckpt


def _load_checkpoint(path: Path) -> object:
    from hmc_app.policy.checkpoint import load_policy

    return load_policy(path)


def _dataset(tmp: Path) -> Path:
    from hmc_app.dataset.build import build_dataset
    from hmc_app.demos.demos import run_episode

    r = run_episode("lift_bottle", "position", "seen", 0, out=tmp / "rec", max_time=0.6, camera_every=25)
    assert r.path is not None
    return Path(build_dataset([r.path], tmp / "ds", image_size=16))


def _missing_array(tmp: Path) -> Path:
    ds = _dataset(tmp)
    victim = next(p for p in sorted(ds.iterdir()) if p.name.startswith("proprio"))
    victim.unlink()
    return ds


def _wrong_shape(tmp: Path) -> Path:
    ds = _dataset(tmp)
    victim = next(p for p in sorted(ds.iterdir()) if p.name.startswith("proprio"))
    victim.write_bytes(victim.read_bytes()[:-8])  # a row cut short
    return ds


def _load_dataset(path: Path) -> object:
    from hmc_app.dataset.dataset import load_dataset

    return load_dataset(path)


def _writer_dies(repeats: int) -> FaultResult:
    """The page's recorder loses its writer process mid-recording (killed; what a full disk
    or a crashed encoder looks like from the loop): the promise is that the simulation runs
    on, the recording stops with a message, and the ticks already written read back."""
    import tempfile

    from hmc_app.record import check_recording
    from hmc_app.teleop.engine import TeleopEngine
    from hmc_app.teleop.recording import RecordingControl

    ok, outcome, lost = True, "", "nothing"
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            engine = TeleopEngine("lift_bottle", realtime=False)
            rc = RecordingControl(engine, folder=tmp)
            rc.start("writer_dies")
            engine.advance(1.0)
            rec = rc.recorder
            assert rec is not None
            rec._proc.kill()
            rec._proc.wait()
            t0 = engine.sim.time
            try:
                engine.advance(1.0)
                runs = engine.sim.time > t0 + 0.9
            except Exception as exc:
                runs, outcome = False, f"the simulation stopped: {type(exc).__name__}: {exc}"
            saved = rc.last_path
            good = runs and not rc.recording and rc.failure is not None and saved is not None
            if good and saved is not None:
                report = check_recording(saved)
                seconds = report.duration
                outcome = f"simulation ran on; recording stopped ({str(rc.failure)[-60:]}); {seconds:.1f} s readable"
                lost = f"{1.0 - seconds:.1f} s of the 1 s recorded before (the writer's open chunk) and all after"
                good = not report.closed_cleanly and seconds > 0.4
            ok = ok and good
    return FaultResult("files", "the page's recorder loses its writer process mid-episode", repeats, outcome, ok, lost)


def _file_faults(repeats: int) -> list[FaultResult]:
    return [
        _writer_dies(repeats),
        _file_fault("checkpoint truncated to half its size", _truncated, _load_checkpoint, repeats),
        _file_fault("checkpoint weights not a safetensors file", _not_safetensors, _load_checkpoint, repeats),
        _file_fault("checkpoint weights of another model size", _other_model, _load_checkpoint, repeats),
        _file_fault("dataset with its proprioception array missing", _missing_array, _load_dataset, repeats),
        _file_fault("dataset array of the wrong size", _wrong_shape, _load_dataset, repeats),
    ]


# -- server -------------------------------------------------------------------------------------
def _server_faults(repeats: int) -> list[FaultResult]:
    import subprocess
    import sys

    outcomes, ok = [], True
    for _ in range(repeats):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            s.listen()
            port = s.getsockname()[1]
            r = subprocess.run(
                [sys.executable, "-m", "hmc_app.cli", "teleop", "--port", str(port), "--duration", "1"],
                capture_output=True,
                text=True,
                timeout=120,
            )
        lines = r.stderr.strip().splitlines()
        good = r.returncode == 2 and len(lines) == 1 and lines[0].startswith("hmc: error:")
        ok = ok and good
        outcomes.append(lines[-1] if lines else f"exit {r.returncode}, no message")
    return [FaultResult("server", "hmc teleop on a port already in use", repeats, outcomes[0][:150], ok)]


# -- page -----------------------------------------------------------------------------------------
def _bad_values(value) -> list:
    """What a malicious or broken client sends for an input holding `value`."""
    if isinstance(value, bool):
        return ["yes", 2, None, [True]]
    if isinstance(value, int | float):
        return ["garbage", float("nan"), float("inf"), 1e12, -1e12, None, [1, 2]]
    if isinstance(value, str):
        return ["x" * 100_000, 123, None, "../../etc/passwd", "\x00\n"]
    return ["garbage", None, 1e12]


def _operator_finite(engine) -> bool:
    op = engine.operator
    values = [v for v in vars(op).values() if isinstance(v, float | np.ndarray)]
    return all(np.isfinite(np.asarray(v, dtype=float)).all() for v in values)


#: Tabs that connect at once in the page's crowd fault.
TABS = 20


def _page_faults(repeats: int) -> list[FaultResult]:
    """A raw websocket client (the bytes a browser sends) puts malformed and out-of-range
    values into every input of the page, sends bytes that are no message at all, and floods
    a slider; the server must stay up, the simulation running, the operator state finite
    and every motor command within its limits."""
    import asyncio
    import io
    import logging

    import msgspec
    import viser
    from websockets.asyncio.client import connect

    from hmc_app.teleop.app import TeleopApp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app = TeleopApp("lift_bottle", port=port, drive_without_client=True)
    app.start()
    watch = _Watch(app.engine.session)
    app.engine.session.listeners.append(watch.check)
    inputs = [
        h for h in app.server.gui._gui_input_handle_from_uuid.values() if not getattr(h._impl, "is_button", False)
    ]
    sent = {"values": 0, "garbage": 0, "flood": 0}
    crowd: dict = {"peak": 0, "left": 0, "ticks": []}

    def message(uuid: str, value) -> bytes:
        return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    async def client() -> bool:
        url = f"ws://127.0.0.1:{port}"
        proto = [f"viser-v{viser.__version__}"]
        async with connect(url, subprotocols=proto, max_size=None) as ws:  # type: ignore[arg-type]
            drain = asyncio.create_task(_drain(ws))
            # A browser's first message, its camera, makes it a connected client whose
            # inputs reach the page's callbacks (viser ignores a client's inputs before).
            await ws.send(msgspec.msgpack.encode(_camera_message()))
            await asyncio.sleep(0.5)
            connected = bool(app.server.get_clients())
            for _ in range(repeats):
                for h in inputs:
                    for bad in _bad_values(h._impl.value):
                        await ws.send(message(h._impl.uuid, bad))
                        sent["values"] += 1
                await asyncio.sleep(0.5)
            slider = next(h for h in inputs if isinstance(h._impl.value, float))
            for k in range(500 * repeats):  # a client flooding updates
                await ws.send(message(slider._impl.uuid, float(k % 7)))
                sent["flood"] += 1
            await asyncio.sleep(0.5)
            drain.cancel()
        for _ in range(repeats):  # bytes that are no message: that connection ends, the server does not
            async with connect(url, subprotocols=proto) as ws:  # type: ignore[arg-type]
                await ws.send(b"\x00\x01 no message")
                sent["garbage"] += 1
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(ws.recv(), 2.0)
        for _ in range(repeats):  # many tabs at once, then all gone: half closing, half cut off
            tabs = [await connect(url, subprotocols=proto, max_size=None) for _ in range(TABS)]  # type: ignore[arg-type]
            drains = [asyncio.create_task(_drain(ws)) for ws in tabs]
            for ws in tabs:
                await ws.send(msgspec.msgpack.encode(_camera_message()))
            await asyncio.sleep(1.5)
            crowd["peak"] = max(crowd["peak"], len(app.server.get_clients()))
            for k, ws in enumerate(tabs):
                if k % 2:
                    ws.transport.abort()
                else:
                    with contextlib.suppress(Exception):
                        await ws.close()
            for d in drains:
                d.cancel()
            await asyncio.sleep(2.0)
            crowd["left"] = max(crowd["left"], len(app.server.get_clients()))
            crowd["ticks"].append(app.engine.session.last.tick if app.engine.session.last else -1)
        async with connect(url, subprotocols=proto) as ws:  # type: ignore[arg-type]
            return connected and ws.protocol.state.name == "OPEN"  # the inputs were heard; still serving

    quiet = logging.getLogger("websockets")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        # viser prints each refused value's traceback: not the campaign's output
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            alive = asyncio.run(client())
            time.sleep(1.0)
    finally:
        quiet.setLevel(level)
        e = app.engine
        running = e.runner.running and e.runner.error is None
        finite = _operator_finite(e)
        shown = _inputs_valid(inputs)
        app.stop()
    ok = alive and running and finite and not shown and not watch.violations
    what = (
        f"{len(inputs)} inputs: wrong types, NaN, ±inf, ±1e12, 100 kB text, paths; "
        f"{sent['flood']} slider updates at once; {sent['garbage']} undecodable messages"
    )
    outcome = (
        "server up, simulation running, operator state finite, every input showing a value in its range, "
        "motor commands within limits and rate"
        if ok
        else f"heard and up={alive} running={running} finite={finite} inputs wrong: {shown[:3]} "
        + "; ".join(watch.violations[:2])
    )
    ticks = crowd["ticks"]
    crowd_ok = (
        alive
        and running
        and not watch.violations
        and crowd["peak"] >= TABS
        and crowd["left"] == 0
        and all(b > a for a, b in zip(ticks, ticks[1:]))
    )
    crowd_outcome = (
        f"{crowd['peak']} clients at the peak, {crowd['left']} left after they went; server up, simulation running, "
        "motor commands within limits and rate"
        if crowd_ok
        else f"peak {crowd['peak']} left {crowd['left']} up={alive} running={running} "
        + "; ".join(watch.violations[:2])
    )
    return [
        FaultResult("page", what, sent["values"] + sent["flood"] + sent["garbage"], outcome, ok),
        FaultResult(
            "page",
            f"{TABS} tabs connecting at once, then half closing and half cut off",
            repeats,
            crowd_outcome,
            crowd_ok,
        ),
    ]


def _camera_message() -> dict:
    from viser import _messages

    return _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(1.6, 1.1, 1.35),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.3, 0.0, 0.7),
        up_direction=(0.0, 0.0, 1.0),
    ).as_serializable_dict()


def _inputs_valid(inputs) -> list[str]:
    """The inputs showing a value that is no value for them: non-finite, out of range, not
    an option (their labels)."""
    bad = []
    for h in inputs:
        v, label = h.value, getattr(h, "label", "?")
        options = getattr(h, "options", None)
        if options is not None:
            if v not in tuple(options):
                bad.append(label)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            lo, hi = getattr(h, "min", None), getattr(h, "max", None)
            if not np.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
                bad.append(label)
    return bad


async def _drain(ws) -> None:
    """Read and drop what the server sends (a client that does not read stalls it)."""
    with contextlib.suppress(Exception):
        while True:
            await ws.recv()


def run_campaign(*, repeats: int = 1, areas: tuple[str, ...] = AREAS) -> list[FaultResult]:
    """Every fault of `areas`, `repeats` times each."""
    runs = {"control": _command_faults, "files": _file_faults, "server": _server_faults, "page": _page_faults}
    out: list[FaultResult] = []
    for area in areas:
        out += runs[area](repeats)
    return out


def format_campaign(results: list[FaultResult]) -> str:
    rows = ["| area | fault injected | injections | outcome | promise held | data lost |", "|---|---|---|---|---|---|"]
    for r in results:
        outcome = r.outcome.replace("|", "/")
        rows.append(
            f"| {r.area} | {r.fault} | {r.injections} | {outcome} | {'yes' if r.ok else '**no**'} | {r.data_lost} |"
        )
    return "\n".join(rows)
