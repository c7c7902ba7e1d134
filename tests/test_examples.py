"""The numbered examples run as a user runs them (a subprocess each, at their smallest
settings, into a temporary --out) and produce what they say: a finite torque table within
the motor limits, a readable MCAP recording, a PNG plot, a finite training loss and a
checkpoint, a rollout recording."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hmc_app.record import read_episode
from hmc_app.robot import UPPER_BODY_JOINTS, torque_limits

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(name: str, *args: str | Path, timeout: float = 240.0) -> str:
    """Run examples/`name` with `args`; its stdout (the test fails with its output otherwise)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.setdefault("MUJOCO_GL", "egl")  # the head camera renders off-screen, as in conftest
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=EXAMPLES.parent,
    )
    assert result.returncode == 0, (
        f"{name} exited {result.returncode}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    )
    return result.stdout


def _path_after(label: str, stdout: str) -> Path:
    """The path printed on the line `<label>: PATH` (optionally followed by ' (...)')."""
    match = re.search(rf"^{label}: (\S+)", stdout, re.MULTILINE)
    assert match, f"no '{label}:' line in\n{stdout}"
    return Path(match.group(1))


def _number(pattern: str, stdout: str) -> float:
    """The number captured by `pattern`'s one group in `stdout`."""
    match = re.search(pattern, stdout, re.MULTILINE)
    assert match, f"no match for {pattern!r} in\n{stdout}"
    return float(match.group(1))


def test_every_example_is_numbered_and_has_a_titled_docstring():
    import ast

    files = sorted(EXAMPLES.glob("*.py"))
    assert [f.name[:3] for f in files] == [f"{i:02d}_" for i in range(1, len(files) + 1)]
    for f in files:
        doc = ast.get_docstring(ast.parse(f.read_text()))
        assert doc, f"{f.name} has no module docstring"
        title, blank = doc.splitlines()[:2]
        assert title and not title.endswith(".") and blank == "", f"{f.name}: the docstring starts with a title line"
        assert f"examples/{f.name}" in doc, f"{f.name}: the docstring says how to run it"


def test_01_the_blended_torque_from_a_hand_built_state_stays_within_the_motor_limits():
    out = _run("01_controller_from_robot_state.py", "--ticks", "60")
    limits = dict(zip(UPPER_BODY_JOINTS, torque_limits(UPPER_BODY_JOINTS)))
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split() and line.split()[0] in limits}
    assert set(rows) == set(UPPER_BODY_JOINTS), out
    for joint, cols in rows.items():
        limit, sent = float(cols[1]), float(cols[7])  # joint, limit, four experts, blend, sent
        assert limit == pytest.approx(limits[joint]) and math.isfinite(sent) and abs(sent) <= limit + 1e-9, cols
    ratio = _number(r"largest \|tau\| / limit = (\S+)", out)
    assert 0 < ratio <= 1.0 and "within motor limits: True" in out


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """Example 02's recording of a short lift_bottle episode with head-camera images."""
    out = tmp_path_factory.mktemp("ex02")
    stdout = _run("02_scripted_episode_recorded.py", "--max-seconds", "1.2", "--camera-every", "50", "--out", out)
    assert re.search(
        r"^lift_bottle / multi / seen seed 0: (success|no success \(\w+\)) after 1\.20 s", stdout, re.MULTILINE
    ), stdout
    path = _path_after("recording", stdout)
    assert path.parent == out and "closed cleanly" in stdout
    return path


def test_02_a_scripted_episode_is_recorded_as_a_readable_mcap(recording):
    episode = read_episode(recording)
    assert episode.closed_cleanly and episode.meta["task"] == "lift_bottle"
    assert len(episode.state) == 600  # 1.2 s at 500 Hz
    assert len(episode.images) == 12 and episode.images[0].ndim == 3  # 10 Hz head camera


def _check_plot(stdout: str) -> None:
    from PIL import Image

    png = _path_after("plot", stdout)
    with Image.open(png) as image:
        assert image.format == "PNG" and image.width > 100 and image.height > 100
    rows = [line.split() for line in stdout.splitlines() if re.match(r"^\s*\d+\.\d\d(\s+-?\d+\.\d\d){4}\s*$", line)]
    assert rows, stdout
    assert np.isfinite(np.array(rows, dtype=float)).all()


def test_03_plots_the_palm_forces_of_example_02s_recording(recording, tmp_path):
    stdout = _run("03_read_recording_plot_forces.py", recording, "--out", tmp_path, "--every", "0.2")
    _check_plot(stdout)
    assert _path_after("plot", stdout).parent == tmp_path


def test_03_records_an_episode_itself_when_given_none(tmp_path):
    stdout = _run("03_read_recording_plot_forces.py", "--out", tmp_path, "--max-seconds", "3")
    assert _path_after("recorded", stdout).is_file()
    _check_plot(stdout)


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("ex04")
    stdout = _run("04_train_tiny_policy.py", "--episodes", "2", "--max-seconds", "1", "--steps", "4", "--out", out)
    return out, stdout


def test_04_trains_a_tiny_policy_to_a_finite_loss_and_a_checkpoint(trained):
    out, stdout = trained
    loss = _number(r"^final loss: (\S+)$", stdout)
    assert math.isfinite(loss) and loss > 0
    assert len(re.findall(r"^episode seed \d: ", stdout, re.MULTILINE)) == 2
    checkpoint = _path_after("checkpoint", stdout)
    assert checkpoint.is_relative_to(out)
    assert {"config.json", "meta.json", "model.safetensors"} <= {p.name for p in checkpoint.iterdir()}


@pytest.mark.parametrize("which", ["shipped", "from_04"])
def test_05_rolls_a_checkpoint_out_and_records_it(which, trained, tmp_path):
    args = [] if which == "shipped" else ["--checkpoint", _path_after("checkpoint", trained[1])]
    stdout = _run("05_roll_out_policy.py", *args, "--max-seconds", "0.5", "--out", tmp_path)
    match = re.search(
        r"^lift_bottle / seen seed 0: (success|no success \(.+\)) after (\S+) s simulated, (\S+) ms",
        stdout,
        re.MULTILINE,
    )
    assert match, stdout
    assert float(match.group(2)) == pytest.approx(0.5, abs=0.01) and float(match.group(3)) > 0
    episode = read_episode(_path_after("recording", stdout))
    assert episode.closed_cleanly and episode.meta["source"] == "policy" and len(episode.state) >= 249
