"""The `hmc` command: help texts, one-line errors, and the commands doing real work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hmc_app.cli import main


def _hmc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hmc_app.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args", [[], ["teleop"], ["bench"], ["bench", "sim"], ["bench", "control"], ["info"]])
def test_every_command_explains_itself(args, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*args, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "usage: hmc" in out and len(out.splitlines()) > 4


@pytest.mark.parametrize(
    "args,message",
    [
        (
            ["teleop", "--task", "sweep_floor", "--duration", "0.1"],
            "unknown task 'sweep_floor'; valid: wipe_table, lift_bottle, open_drawer",
        ),
        (["teleop", "--variation", "novel", "--duration", "0.1"], "unknown variation 'novel'; valid: seen, unseen"),
        (["teleop", "--robot-xml", "/nonexistent/g1.xml", "--duration", "0.1"], "no such file"),
        (["bench", "sim", "--tasks", "sweep_floor"], "unknown task"),
        (["teleop", "--stale-after", "0", "--duration", "0.1"], "--stale-after must lie in (0, 60] seconds, got 0"),
    ],
)
def test_user_mistakes_get_one_line_errors_not_tracebacks(args, message):
    result = _hmc(*args)
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_output_to_a_reader_that_went_away_ends_quietly():
    """`hmc ... | head`: the reader closes the pipe before the command prints; the command
    ends with status 141 (128 + SIGPIPE) and nothing on stderr, not a BrokenPipeError."""
    read, write = os.pipe()
    os.close(read)  # nobody reads: the command's first write fails
    try:
        result = subprocess.run(
            [sys.executable, "-m", "hmc_app.cli", "info"],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
        )
    finally:
        os.close(write)
    assert result.returncode == 141, result.stderr
    assert result.stderr == ""


def test_teleop_runs_the_simulation_in_real_time_and_reports_status():
    result = _hmc("teleop", "--task", "lift_bottle", "--duration", "1.2")
    assert result.returncode == 0, result.stderr
    assert "t=  1.0 s" in result.stdout and "success=no" in result.stdout


def test_teleop_stopped_by_sigterm_shuts_down_cleanly():
    # A service manager's stop (or `kill`): the page stops as with Ctrl-C, its shared memory
    # freed (no resource-tracker warning of leaked segments), exit status 0.
    proc = subprocess.Popen(
        [sys.executable, "-m", "hmc_app.cli", "teleop", "--task", "lift_bottle", "--port", "8097"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = ""
        deadline = time.monotonic() + 120
        while "Ctrl-C stops" not in line and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(2.0)  # the loop runs and the head-camera process has started
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "leaked" not in err, err


def test_teleop_warns_when_serving_beyond_this_machine():
    result = _hmc("teleop", "--host", "0.0.0.0", "--duration", "0.05")
    assert "anyone who can reach port 8080 can drive the robot" in result.stderr


def test_bench_sim_prints_a_row_per_task():
    result = _hmc("bench", "sim", "--ticks", "50")
    assert result.returncode == 0, result.stderr
    for task in ("wipe_table", "lift_bottle", "open_drawer"):
        assert f"| {task} |" in result.stdout


def test_bench_control_prints_the_ratio_per_task():
    result = _hmc("bench", "control", "--ticks", "20", "--tasks", "lift_bottle")
    assert result.returncode == 0, result.stderr
    assert "| lift_bottle |" in result.stdout and "ratio" in result.stdout


def test_bench_policy_prints_latency_and_throughput():
    result = _hmc("bench", "policy", "--size", "tiny", "--threads", "1")
    assert result.returncode == 0, result.stderr
    assert "inference p50 / p95 (ms), torch" in result.stdout and "| tiny |" in result.stdout
    assert "ONNX Runtime" in result.stdout


def test_bench_policy_measures_the_time_token_configuration_and_rejects_a_bad_one():
    from hmc_app.policy.bench import bench_policy

    plain = bench_policy(size="tiny", calls=3, train_steps=1, batch_size=2)
    timed = bench_policy(size="tiny", calls=3, train_steps=1, batch_size=2, time_token=8)
    assert timed["size"] == "tiny, time token 8" and timed["params"] > plain["params"]  # the token's MLP
    bad = _hmc("bench", "policy", "--size", "tiny", "--time-frequencies", "17")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("hmc: error: --time-frequencies")


def test_the_cli_picks_the_gl_backend_before_anything_imports_mujoco():
    """MuJoCo reads MUJOCO_GL when it is first imported: `hmc` sets EGL for a machine
    without a display at import, so nothing the CLI module imports may load MuJoCo first
    (the head camera of `hmc eval`'s and `hmc demos`' workers would fall back to GLFW)."""
    code = "import sys, hmc_app.cli; print(sorted(m for m in ('mujoco', 'pinocchio', 'numba') if m in sys.modules))"
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout
