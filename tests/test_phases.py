"""Event-driven scripts: phases end on what the robot senses, and the recording says so.

Ground truth is the simulator's: when a script says it felt contact, the true contact
force on that hand is there; when it says the hand arrived, the true palm is near its
target; the phases and experts the recording's events name are the ones that ran.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hmc_app.cli import main
from hmc_app.control import EXPERTS
from hmc_app.demos import run_episode
from hmc_app.demos.demos import expert_class, make_expert, recorder_available
from hmc_app.demos.phase_matrix import Cell, matrix_cells, premise_cells
from hmc_app.errors import ConfigError


def _truth_at_changes(task: str, seed: int = 0, **kw):
    """Run a multi episode; return its result and, per phase change, the true hand forces
    [N] (2,) at the command tick where the script changed phase."""
    forces: list[np.ndarray] = []
    times: list[float] = []
    sessions = []

    def listen(rec):
        times.append(sessions[0].sim.time)
        forces.append(np.linalg.norm(rec.palm_force_truth, axis=1))

    result = run_episode(task, "multi", "seen", seed, listener=listen, on_session=sessions.append, **kw)
    at = {}
    for change in result.transitions[1:]:
        k = int(np.searchsorted(times, change.time - 1e-9))
        at[change.phase] = (change, forces[max(k - 1, 0)])
    return result, at


def test_the_bottle_script_squeezes_until_both_hands_feel_the_bottle_and_lifts_until_it_rose():
    result, at = _truth_at_changes("lift_bottle")
    assert [c.phase for c in result.transitions] == ["reach", "squeeze", "lift", "hold"]
    assert [c.expert for c in result.transitions] == ["position", *["cartesian_impedance"] * 3]
    assert at["squeeze"][0].cause.startswith("arrived")
    change, truth = at["lift"]
    assert change.cause.startswith("contact")
    # The squeeze is sensed where it truly is: each hand carries at least 5 N of true contact.
    assert truth.min() > 5.0, truth
    assert at["hold"][0].cause.startswith("moved")
    assert result.success


def test_the_wipe_script_presses_until_the_palm_feels_the_table():
    result, at = _truth_at_changes("wipe_table", max_time=6.0)
    assert [c.phase for c in result.transitions[:3]] == ["approach", "press", "wipe"]
    assert result.transitions[0].expert == "position" and result.transitions[1].expert == "hybrid"
    change, truth = at["wipe"]
    assert change.cause.startswith("contact: right palm")
    assert truth[1] > 5.0, truth  # the right hand is really on the table


def test_a_phase_whose_event_never_comes_ends_at_its_timeout(monkeypatch):
    # Waiting for a 500 N squeeze that the 15 N spring never gives, the squeeze ends on its
    # safety net: its 1.5 s motion + 2 s after it began.
    import hmc_app.demos.lift_bottle_expert as lb

    monkeypatch.setattr(lb, "SQUEEZE_SENSED", 500.0)
    result = run_episode("lift_bottle", "multi", "seen", 0, max_time=6.0)
    squeeze, lift = result.transitions[1:3]
    assert (squeeze.phase, lift.phase, lift.cause) == ("squeeze", "lift", "timeout")
    assert lift.time - squeeze.time == pytest.approx(3.5, abs=0.03)


def test_a_soft_pull_cannot_break_the_drawer_s_latch_and_the_operator_gives_up_without_stepping_back():
    # Seen drawer, seed 1000: the compliant kind's hook ends on its timeout a little short of
    # the bar, and its 400 N/m spring, drawn back the same 5 cm as every kind, pulls short of
    # the 27 N the latch holds. The palm's first 2 cm back are slack, not the drawer: the
    # unlatching event counts from where the palm first pulls on the bar, so it does not
    # fire, and the operator gives up instead of stepping back. Ground truth: the slide
    # joint and the pelvis.
    from hmc_app.sim.tasks.open_drawer import LATCH_RANGE

    def watch(log):
        def on_session(session):
            log["sim"] = session.sim
            log["x0"] = float(session.sim.data.qpos[0])
            log["opening"] = []

        def listener(rec):
            sim = log["sim"]
            log["opening"].append((sim.time, float(sim.data.joint("drawer_slide").qpos[0])))
            log["retreat"] = max(log.get("retreat", 0.0), log["x0"] - float(sim.data.qpos[0]))

        return on_session, listener

    soft: dict = {}
    on_session, listener = watch(soft)
    result = run_episode("open_drawer", "compliant", "seen", 1000, on_session=on_session, listener=listener)
    assert not result.success
    assert result.failure is not None and result.failure.startswith("script gave up: unlatch"), result.failure
    assert "unlatch" in result.phases and "pull" not in result.phases
    assert max(o for _, o in soft["opening"]) < LATCH_RANGE  # never past the latch
    assert soft["retreat"] < 0.02, soft["retreat"]  # the base did not step back with the hand hooked

    # Unseen drawer, seed 1000: the multi kind's stiff unlatching profile breaks the latch,
    # and its pull (the base stepping back) begins with the drawer truly past the latch.
    stiff: dict = {}
    on_session, listener = watch(stiff)
    result = run_episode("open_drawer", "multi", "unseen", 1000, on_session=on_session, listener=listener, max_time=14)
    (pull,) = [c for c in result.transitions if c.phase == "pull"]
    assert pull.cause.startswith("moved"), pull
    opening_then = next(o for t, o in stiff["opening"] if t >= pull.time - 1e-9)
    assert opening_then >= LATCH_RANGE, (pull, opening_then)


@pytest.mark.skipif(not recorder_available(), reason="the MCAP recorder is not installed")
def test_a_recording_carries_the_phase_plan_and_every_phase_change(tmp_path):
    from hmc_app.record import read_episode

    result = run_episode("lift_bottle", "multi", "seen", 0, out=tmp_path, max_time=4.0)
    assert result.path is not None
    ep = read_episode(result.path)
    plan = json.loads(ep.meta["phase_plan"])
    assert [row["phase"] for row in plan] == ["reach", "squeeze", "lift", "hold"]
    assert plan[0]["expert"] == "position" and plan[1]["until"].startswith("contact")
    events = [e for e in ep.events if e.kind == "phase"]
    assert [(e.data["phase"], e.data["expert"]) for e in events] == [(c.phase, c.expert) for c in result.transitions]
    # The recorded commands agree: the position expert before the squeeze began, not after.
    t_squeeze = events[1].time
    mod = ep.command.modality
    assert set(mod[ep.command.time < t_squeeze - 0.02]) == {EXPERTS.index("position")}
    assert EXPERTS.index("position") not in set(mod[ep.command.time > t_squeeze + 0.02])


def test_a_phase_given_to_another_expert_runs_that_expert_there_only():
    records = []
    result = run_episode(
        "lift_bottle",
        "multi",
        "seen",
        0,
        max_time=2.0,
        phase_experts={"reach": "joint_impedance"},
        listener=records.append,
    )
    assert result.transitions[0].expert == "joint_impedance"
    ji = EXPERTS.index("joint_impedance")
    reach = [r for r in records if r.command is not None][:50]
    assert all(r.command.modality == ji for r in reach)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"phase_experts": {"fly": "position"}}, "has no phase 'fly'"),
        ({"phase_experts": {"reach": "stiff"}}, "unknown expert 'stiff'"),
    ],
)
def test_bad_phase_swaps_are_config_errors(kw, message):
    with pytest.raises(ConfigError, match=message):
        make_expert("lift_bottle", "multi", **kw)
    with pytest.raises(ConfigError, match="multi kind only"):
        make_expert("lift_bottle", "position", phase_experts={"reach": "hybrid"})


def test_every_task_s_multi_script_uses_the_position_expert_and_another():
    for task in ("wipe_table", "lift_bottle", "open_drawer"):
        experts = {p.expert for p in expert_class(task).PHASES}
        assert "position" in experts and len(experts) >= 2, task


def test_the_matrix_and_premise_cells_cover_every_phase_and_kind():
    cells = matrix_cells(["lift_bottle"], ["seen"])
    assert cells[0] == Cell("lift_bottle", "seen", "multi")
    assert len(cells) == 1 + 4 * 3  # four phases, three other experts each
    assert len({c.key for c in cells}) == len(cells)
    assert [c.kind for c in premise_cells(["wipe_table"], ["seen", "unseen"])] == ["position", "multi", "compliant"] * 2
    with pytest.raises(ConfigError, match="no task has phase"):
        matrix_cells(["lift_bottle"], ["seen"], ["pull"])


def test_hmc_matrix_writes_its_tables_and_resumes_without_rerunning(tmp_path, capsys):
    argv = ["matrix", "--tasks", "lift_bottle", "--variations", "seen", "--phases", "squeeze", "--episodes", "1"]
    argv += ["--out", str(tmp_path), "--workers", "2", "--no-progress"]
    assert main(argv) == 0
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4  # the multi script and the squeeze by each of the other three experts
    md = (tmp_path / "matrix.md").read_text()
    assert "| squeeze |" in md and "1/1 *" in md  # the script's own expert succeeded
    csv_rows = (tmp_path / "matrix.csv").read_text().splitlines()
    assert csv_rows[0].startswith("task,phase,expert") and len(csv_rows) == 1 + 4
    # A line cut short by a crash is ignored and its episode runs again; the others do not.
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines[:3]) + "\n" + lines[3][:20])
    assert main(argv) == 0
    again = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len([x for x in again if x.endswith("}")]) == 4
    assert (tmp_path / "matrix.md").read_text() == md
    capsys.readouterr()
    assert main(["matrix", "--tasks", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hmc: error:") and "unknown task 'nope'" in err[-1]


def test_the_code_key_ignores_docstrings_and_comments_but_not_code():
    from hmc_app.code_key import code_only as _code_only

    a = 'def f(x):\n    """Doc."""\n    return x + 1  # one\n'
    b = 'def f(x):\n    """Another doc."""\n    # a comment\n    return x + 1\n'
    c = 'def f(x):\n    """Doc."""\n    return x + 2\n'
    assert _code_only(a) == _code_only(b) != _code_only(c)


@pytest.mark.skipif(not recorder_available(), reason="the MCAP recorder is not installed")
def test_a_dataset_knows_each_sample_s_phase(tmp_path):
    from hmc_app.dataset import build_dataset, load_dataset

    result = run_episode("lift_bottle", "multi", "seen", 0, out=tmp_path / "rec", max_time=4.0)
    assert result.path is not None
    build_dataset([result.path], tmp_path / "ds", rate=25.0, image_size=16, chunk=2)
    ds = load_dataset(tmp_path / "ds")
    names = ds.episodes[0]["phases"]
    assert names == ["reach", "squeeze", "lift", "hold"]
    phase, t = np.asarray(ds.arrays["phase"]), np.asarray(ds.arrays["time"])
    starts = [c.time for c in result.transitions]
    for k, change in enumerate(result.transitions):
        end = starts[k + 1] if k + 1 < len(starts) else np.inf
        inside = (t >= change.time + 1e-6) & (t < end - 1e-6)
        assert inside.any() and (phase[inside] == names.index(change.phase)).all(), change


def test_the_scripts_position_expert_tracks_free_space_as_the_page_s_does():
    # The position expert has no gravity term; like the page, the scripts correct its sag in
    # the joint targets, so the free-space reach tracks within a centimetre on average (it
    # sagged 1.5-1.9 cm without the correction), closer than the soft Cartesian spring.
    own = run_episode("lift_bottle", "multi", "seen", 1, max_time=1.5)
    soft = run_episode("lift_bottle", "multi", "seen", 1, max_time=1.5, phase_experts={"reach": "cartesian_impedance"})
    assert own.phase_tracking["reach"] < 0.01, own.phase_tracking
    assert own.phase_tracking["reach"] < soft.phase_tracking["reach"], (own.phase_tracking, soft.phase_tracking)


def test_triggers_that_count_from_a_load_in_two_directions_cannot_be_combined():
    from hmc_app.demos.triggers import AllOf, Moved

    one = Moved(hand=1, direction=(-1.0, 0.0, 0.0), from_load=True)
    AllOf(triggers=(one, Moved(hand=1, direction=(0.0, 0.0, 1.0))))  # one load direction: fine
    with pytest.raises(ConfigError, match="one direction"):
        AllOf(triggers=(one, Moved(hand=1, direction=(0.0, 0.0, 1.0), from_load=True)))
