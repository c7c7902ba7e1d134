"""`hmc bench faults`: faults injected for real, each outcome measured, as a table.

Every fault is injected `repeats` times into the real parts (the simulator, the
HMC-Controller, checkpoints and datasets on disk, a listening port), and the outcome is
checked against what the app promises:

* control: a NaN, +inf, -inf or 1e9 in each entry group of every field of an operator
  command (targets, every expert's profile, the blend weights, the lower-body command), and
  finite values out of range (weights off the simplex, negative gains, forces and limits in
  every profile field, joint targets past every limit and palm targets metres away):
  either the command is refused when it is made (`HmcError`), or the controller takes it
  and every motor command that follows is finite, within the motors' torque limits and
  within the torque rate limit; commands that stop: damping within the watchdog's 0.5 s,
  and a resumption without a torque step over the rate limit; commands that stop in the
  middle of a fast waist swing: damping on time, no motor commanded past its limit, the
  upper body brought to rest;
* files: the recorder's faults (`hmc_app.bench.recorder_faults`: its writer killed, a full
  disk, the recording process killed, recordings of other schema versions), truncated,
  non-safetensors and wrong-model checkpoints, datasets with an array missing or of the
  wrong shape: a one-line `HmcError`, the file untouched, the completed chunks readable;
* server: a second server on a port in use: a one-line error; a host that is not loopback:
  the page serves and first warns that anyone who can reach the port can drive the robot;
* page (`hmc_app.bench.page_faults`): a raw websocket client puts wrong types, NaN, ±inf,
  ±1e12, 100 kB strings and paths into every input of the page, floods a slider and sends
  undecodable bytes; twenty tabs come and go; the operator thread stalls;
* browser: a Chromium tab killed in the middle of a gizmo drag (needs playwright).

`FaultResult.ok` is whether the promise held in every injection; the table says what
happened. The suite runs the campaign with one repeat (tests/faults); a longer setting is
`hmc bench faults --repeats N`.
"""

from __future__ import annotations

import dataclasses
import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from hmc_app.bench.fault_result import FaultResult, MotorWatch, file_fault
from hmc_app.bench.page_faults import browser_faults, page_faults
from hmc_app.bench.recorder_faults import recorder_faults

__all__ = ["FaultResult", "run_campaign", "format_campaign", "BAD_VALUES", "AREAS"]

#: The values put into a command field.
BAD_VALUES = (float("nan"), float("inf"), float("-inf"), 1e9)
#: The campaign's areas, in the table's order.
AREAS = ("control", "files", "server", "page", "browser")
_TICKS_AFTER = 40  # control ticks stepped after each injected command (80 ms)
#: [rad] the waist swing the operator goes silent in (the arms, flung by it, pass 30 rad/s).
SWING = 1.5


# -- control ------------------------------------------------------------------------------------
def _replaced(obj, path: tuple[str, ...], bad: float, *, every: bool = False):
    """A copy of dataclass `obj` with the first entry (`every`: every entry) of the field at
    `path` set to `bad`, made through the dataclass constructors (their checks run, as for
    any caller)."""
    name, rest = path[0], path[1:]
    value = getattr(obj, name)
    if rest:
        return dataclasses.replace(obj, **{name: _replaced(value, rest, bad, every=every)})
    if isinstance(value, np.ndarray):
        new = np.array(value, dtype=float, copy=True)
        new.flat[: new.size if every else 1] = bad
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


def _control_session():
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    session = ControlSession(Simulation("lift_bottle", seed=0))
    session.command(session.hold_command())
    for _ in range(50):
        session.step()
    return session


def _inject(session, watch: MotorWatch, commands, *, must_refuse: frozenset[str] = frozenset()) -> tuple[int, int]:
    """Send each command that `commands` ((label, callable) pairs, the callable raising
    `HmcError` when the command is refused as it is made) makes, `_TICKS_AFTER` ticks each,
    then a good command for as many: (refused, taken). A refusal by another exception, or a
    command taken whose label is in `must_refuse`, is the app's fault and is recorded in
    `watch`."""
    from hmc_app.errors import HmcError

    refused = taken = 0
    for label, make in commands:
        try:
            cmd = make()
        except HmcError:
            refused += 1
            continue
        except (ValueError, TypeError) as exc:  # not a typed refusal: a fault of the app
            watch.violations.append(f"{label}: {type(exc).__name__}")
            continue
        taken += 1
        if label in must_refuse:
            watch.violations.append(f"{label}: taken, must be refused")
        session.command(cmd)
        for _ in range(_TICKS_AFTER):
            watch.check(session.step())
        session.command(session.hold_command())  # back to a good command
        for _ in range(_TICKS_AFTER):
            watch.check(session.step())
    return refused, taken


def _injected(what: str, refused: int, taken: int, watch: MotorWatch) -> FaultResult:
    outcome = f"{refused} refused when made, {taken} taken: every motor command finite, within limits and rate"
    ok = not watch.violations
    if not ok:
        outcome = f"{len(watch.violations)} violations, first: {watch.violations[0]}"
        watch.violations.clear()
    return FaultResult("control", what, refused + taken, outcome, ok)


def _command_faults(repeats: int) -> list[FaultResult]:
    session = _control_session()
    watch = MotorWatch(session)
    hold = session.hold_command()
    groups: dict[str, list[tuple[str, ...]]] = {}
    for path in _fields(hold):
        groups.setdefault(path[0] if path[0] != "profiles" else f"profiles.{path[1]}", []).append(path)
    results = []
    for group, paths in groups.items():
        commands = [
            (f"{'.'.join(path)}={bad}", lambda path=path, bad=bad: _replaced(hold, path, bad))
            for _ in range(repeats)
            for path in paths
            for bad in BAD_VALUES
        ]
        fields = ", ".join(".".join(p[1:] if group.startswith("profiles") else p) for p in paths)
        what = f"NaN, ±inf, 1e9 in {group} ({fields})"
        results.append(_injected(what, *_inject(session, watch, commands), watch))
    results += _out_of_range(session, watch, hold, groups, repeats)
    results.append(_silence(session, watch, repeats))
    results.append(_silence_mid_swing(repeats))
    results += _policy_faults(repeats)
    return results


#: Blend weights off the simplex: above 1, negative, summing to 2, all zero.
OFF_SIMPLEX = ((2.0, -1.0, 0.0, 0.0), (-0.25, 0.5, 0.5, 0.25), (0.5, 0.5, 0.5, 0.5), (0.0, 0.0, 0.0, 0.0))
#: Out-of-range profile values: negative gains, forces and limits, in every entry of a field.
NEGATIVE_VALUES = (-1.0, -1e9)
#: Profile fields whose sign is a direction (the hybrid expert's force set-point), where a
#: negative value is a command; in every other field it is refused.
SIGNED_FIELDS = frozenset({"force"})
#: Finite targets out of the robot's reach: joint targets [rad] past every limit and palm
#: targets [m] metres away, in every entry of a field.
FAR_TARGETS = (10.0, -10.0)


def _out_of_range(session, watch: MotorWatch, hold, groups: dict, repeats: int) -> list[FaultResult]:
    """Finite values outside what a field means: weights off the simplex, negative entries in
    every profile field, and targets far beyond the joint limits and the workspace (every
    entry of the field at once). The profile and target faults are sent with all four
    experts blended equally, so every field is in force."""

    def weights(g):
        return lambda: dataclasses.replace(hold, weights=np.array(g))

    blend = dataclasses.replace(hold, weights=np.full(4, 0.25))
    results = []
    commands = [(f"weights={g}", weights(g)) for _ in range(repeats) for g in OFF_SIMPLEX]
    results.append(_injected("weights off the simplex", *_inject(session, watch, commands), watch))

    def every_entry(paths, values, what: str, *, refused_unless_signed: bool = False) -> FaultResult:
        labelled = [(f"{'.'.join(path)}={v}", path, v) for path in paths for v in values]
        commands = [
            (label, lambda path=path, v=v: _replaced(blend, path, v, every=True))
            for _ in range(repeats)
            for label, path, v in labelled
        ]
        # a negative gain, damping or limit must be refused; a signed set-point is a command
        must = frozenset(label for label, path, _ in labelled if path[-1] not in SIGNED_FIELDS)
        return _injected(
            what, *_inject(session, watch, commands, must_refuse=must if refused_unless_signed else frozenset()), watch
        )

    profile_paths = [p for g, paths in groups.items() if g.startswith("profiles") for p in paths]
    what = "negative values in every profile field (-1, -1e9)"
    results.append(every_entry(profile_paths, NEGATIVE_VALUES, what, refused_unless_signed=True))
    target_paths = [p for p in groups.get("targets", []) if p[-1] in ("q_d", "palm_position")]
    what = "targets out of reach: every joint target at ±10 rad, both palms 10 m away"
    results.append(every_entry(target_paths, FAR_TARGETS, what))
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
                watch = MotorWatch(engine.session)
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


def _silence(session, watch: MotorWatch, repeats: int) -> FaultResult:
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


def _silence_mid_swing(repeats: int) -> FaultResult:
    """Commands stop while the upper body moves fast: the position expert swings the waist
    `SWING` rad, and 0.3 s into the swing the operator goes silent. The damping must come
    within the watchdog's timeout, command no motor past its limit however fast the joints
    move (`damping_gains`), and bring the upper body to rest."""
    from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS

    peaks, rests, damped = [], [], []
    ok = True
    first = ""
    for _ in range(repeats):
        session = _control_session()
        watch = MotorWatch(session)
        hold = session.hold_command()
        q_d = hold.targets.q_d.copy()
        q_d[UPPER_BODY_JOINTS.index("waist_yaw_joint")] += SWING
        swing = dataclasses.replace(
            hold, targets=dataclasses.replace(hold.targets, q_d=q_d), weights=np.eye(4)[0], modality=0
        )
        timeout = session.controller.config.watchdog_timeout
        t0 = session.sim.time
        while session.sim.time - t0 < 0.3:  # the operator streams the swing's target, then goes silent
            session.command(swing)
            watch.check(session.step())
        t_quiet = session.sim.time
        damped_at = rest_at = None
        peak = 0.0
        while session.sim.time - t_quiet < timeout + 1.5:
            rec = session.step()  # no new command: the operator went silent mid-swing
            watch.check(rec)
            speed = float(np.abs(rec.state.dq).max())
            if damped_at is None and rec.mode.startswith("damping"):
                damped_at = session.sim.time - t_quiet
                peak = speed
            if damped_at is not None and rest_at is None and speed < 0.5:
                rest_at = session.sim.time - t_quiet - damped_at
        damped.append(damped_at)
        peaks.append(peak)
        rests.append(rest_at)
        good = damped_at is not None and damped_at <= timeout + 2 * session.sim.control_dt and rest_at is not None
        if watch.violations and not first:
            first = watch.violations[0]
        ok = ok and good and not watch.violations
    when = ", ".join("never" if d is None else f"{d:.3f} s" for d in damped)
    braked = ", ".join("not" if r is None else f"{r:.2f} s" for r in rests)
    outcome = (
        f"damping after {when}, the fastest joint then at {', '.join(f'{p:.0f}' for p in peaks)} rad/s; "
        f"at rest (every joint under 0.5 rad/s) {braked} later; every motor command within limits and rate"
    )
    if first:
        outcome = first
    return FaultResult(
        "control", f"operator commands stop 0.3 s into a {SWING} rad waist swing (watchdog)", repeats, outcome, ok
    )


# -- files --------------------------------------------------------------------------------------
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


def _file_faults(repeats: int) -> list[FaultResult]:
    return [
        *recorder_faults(repeats),
        file_fault("checkpoint truncated to half its size", _truncated, _load_checkpoint, repeats),
        file_fault("checkpoint weights not a safetensors file", _not_safetensors, _load_checkpoint, repeats),
        file_fault("checkpoint weights of another model size", _other_model, _load_checkpoint, repeats),
        file_fault("dataset with its proprioception array missing", _missing_array, _load_dataset, repeats),
        file_fault("dataset array of the wrong size", _wrong_shape, _load_dataset, repeats),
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
        outcomes.append((lines[-1] if lines else f"exit {r.returncode}, no message").replace(str(port), "PORT"))
    return [
        FaultResult("server", "hmc teleop on a port already in use", repeats, outcomes[0][:150], ok),
        _open_host(repeats),
    ]


def _open_host(repeats: int) -> FaultResult:
    """`hmc teleop --host 0.0.0.0`: the page serves (it was asked to), and the first thing it
    says, on stderr, is that anyone who can reach the port can drive the robot."""
    import subprocess
    import sys

    outcomes, ok = [], True
    for _ in range(repeats):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "hmc_app.cli",
                "teleop",
                "--host",
                "0.0.0.0",
                "--port",
                str(port),
                "--duration",
                "0.5",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        lines = r.stderr.strip().splitlines()
        first = lines[0] if lines else ""
        good = r.returncode == 0 and first.startswith("hmc: warning:") and "can drive the robot" in first
        ok = ok and good
        outcomes.append((first or f"exit {r.returncode}, no warning").replace(str(port), "PORT"))
    outcome = f"served, first saying: {outcomes[0][:130]}" if ok else outcomes[0][:150]
    return FaultResult("server", "hmc teleop on a host that is not loopback (0.0.0.0)", repeats, outcome, ok)


def run_campaign(*, repeats: int = 1, areas: tuple[str, ...] = AREAS) -> list[FaultResult]:
    """Every fault of `areas`, `repeats` times each."""
    runs = {
        "control": _command_faults,
        "files": _file_faults,
        "server": _server_faults,
        "page": page_faults,
        "browser": browser_faults,
    }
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
