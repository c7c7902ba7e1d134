"""`hmc experiment`: a tiny experiment file run end to end (real demos, datasets, trainings
and seeded trials), resumed after interruptions, and reported; the plan's content keys;
the statistics against known answers; the file's one-line errors."""

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from hmc_app.cli import main
from hmc_app.errors import ConfigError
from hmc_app.experiment import load_experiment, plan_steps, report_experiment, run_experiment
from hmc_app.experiment.statistics import paired_difference, spread

TINY = """
task = "open_drawer"
variants = ["hmc", "hmc_hard_switch", "hmc_scratch"]
sweep = ["hmc"]

[data.position]
episodes = 1
seed = 500
max_seconds = 1.5
camera_every = 25

[data.multi]
episodes = 2
seed = 600
max_seconds = 1.5
camera_every = 25
counts = [1, 2]

[recipe]
steps = 3
pretrain_steps = 2
batch_size = 4
val_every = 2
seeds = [0]

[evaluation]
variations = ["seen"]
trials = 2
max_seconds = 0.4
"""


def _write(folder: Path, text: str = TINY) -> Path:
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def _by_name(config):
    return {s.name: s for s in plan_steps(config)}


def test_a_tiny_experiment_runs_end_to_end_resumes_and_reports(tmp_path, capsys):
    config = load_experiment(_write(tmp_path))
    lines: list[str] = []
    # Interrupted after the trainings: nothing evaluated yet.
    run_experiment(config, only=lambda s: s.kind != "eval", log=lines.append)
    steps = _by_name(config)
    assert all(s.done for s in steps.values() if s.kind != "eval")
    assert not any(s.done for s in steps.values() if s.kind == "eval")

    # A demos step cut short: one episode's line and its done marker lost, the recording half there.
    demos = steps["demos/multi-seen"]
    rows = (demos.folder / "episodes.jsonl").read_text().splitlines()
    kept = json.loads(rows[0])
    (demos.folder / "episodes.jsonl").write_text(rows[0] + "\n")
    (demos.folder / "done.json").unlink()
    kept_mtime = Path(kept["path"]).stat().st_mtime_ns
    capsys.readouterr()
    assert main(["experiment", "status", str(tmp_path / "tiny.toml")]) == 0
    status = capsys.readouterr().out
    assert "started  demos/multi-seen" in status and "(1 episodes recorded)" in status
    pretrain = steps["train/pretrain-positionall-s0"]
    weights_before = (pretrain.folder / "run" / "best" / "model.safetensors").read_bytes()

    lines.clear()
    run_experiment(config, log=lines.append)
    steps = _by_name(config)
    assert all(s.done for s in steps.values())
    assert any("1 episodes there, 1 to run" in line for line in lines)
    assert Path(kept["path"]).stat().st_mtime_ns == kept_mtime  # the finished episode was not rerun
    assert len((demos.folder / "episodes.jsonl").read_text().splitlines()) == 2
    assert not any(line.startswith("train ") for line in lines)  # the trainings were made and stay
    assert (pretrain.folder / "run" / "best" / "model.safetensors").read_bytes() == weights_before

    # Every variant played the same trial seeds; the hard switch is what its rows say.
    evals = [s for s in steps.values() if s.kind == "eval"]
    assert {s.info["variant"] for s in evals} == {"hmc", "hmc_hard_switch", "hmc_scratch"}
    assert len(evals) == 4  # hmc at 1 and 2 demonstrations (the sweep), the others at 2
    for s in evals:
        with open(s.folder / "trials.csv") as f:
            trial_rows = list(csv.DictReader(f))
        assert sorted(int(r["seed"]) for r in trial_rows) == [1000, 1001]
        assert {r["router"] for r in trial_rows} == {"hard" if s.info["variant"] == "hmc_hard_switch" else "soft"}

    # The from-scratch run is normalised by the position (pretraining) data, as the recipe says.
    from hmc_app.dataset.dataset import load_dataset
    from hmc_app.policy.checkpoint import load_policy

    scratch = steps["train/scratch-multi2-s0"]
    position = load_dataset(steps["dataset/positionall"].folder / "dataset")
    model = load_policy(scratch.folder / "run" / "best")
    stats = position.stats_vector("proprio")
    np.testing.assert_allclose(model.proprio_mean.numpy()[: len(stats["mean"])], stats["mean"], rtol=1e-5, atol=1e-6)

    # An evaluation cut after its first trial: a rerun keeps that trial and runs the other.
    ev = steps["eval/hmc-multi2-s0"]
    with open(ev.folder / "trials.csv") as f:
        reader = csv.DictReader(f)
        fields, first = reader.fieldnames, next(reader)
    first["duration"] = "123.0"  # a mark a rerun of this trial would not reproduce
    with open(ev.folder / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields or [])
        w.writeheader()
        w.writerow(first)
    (ev.folder / "done.json").unlink()
    lines.clear()
    run_experiment(config, log=lines.append)
    assert "1 made" not in lines[0] and "1 to make" in lines[0]
    with open(ev.folder / "trials.csv") as f:
        after = {r["seed"]: r for r in csv.DictReader(f)}
    assert after[first["seed"]]["duration"] == "123.0" and len(after) == 2

    report = report_experiment(config, docs=tmp_path / "results.md")
    text = report.read_text()
    assert "HMC (ours)" in text and "HMC (w/o soft routing, hard switch)" in text
    assert "4 of 4 evaluation steps complete (8 trials so far)" in text
    assert (tmp_path / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    docs = (tmp_path / "results.md").read_text()
    assert docs.count("<!-- experiment tiny -->") == 1
    report_experiment(config, docs=tmp_path / "results.md")  # replaced, not appended twice
    assert (tmp_path / "results.md").read_text().count("<!-- experiment tiny -->") == 1
    (tmp_path / "docs").mkdir()
    report_experiment(config, docs=tmp_path / "docs" / "results.md")  # the plot's link from another folder
    link = re.search(r"!\[success against demonstrations\]\(([^)]+)\)", (tmp_path / "docs" / "results.md").read_text())
    assert link is not None and link.group(1) == "../sweep.png" and (tmp_path / "docs" / link.group(1)).is_file()


def test_a_changed_setting_remakes_only_the_steps_it_decides(tmp_path):
    before = _by_name(load_experiment(_write(tmp_path)))
    after = _by_name(load_experiment(_write(tmp_path, TINY.replace("steps = 3", "steps = 4"))))
    assert before.keys() == after.keys()
    for name, step in before.items():
        same = step.key == after[name].key
        decided = name.startswith(("train/finetune", "train/scratch", "eval/"))
        assert same != decided, name
    trials = _by_name(load_experiment(_write(tmp_path, TINY.replace("trials = 2", "trials = 3"))))
    assert all((s.key == trials[n].key) != (s.kind == "eval") for n, s in before.items())


def test_statistics_give_the_known_answers():
    ones = {s: {k: 1.0 for k in range(30)} for s in range(3)}
    zeros = {s: {k: 0.0 for k in range(30)} for s in range(3)}
    d = paired_difference(ones, zeros)
    assert d is not None and (d.mean, d.low, d.high) == (1.0, 1.0, 1.0) and d.separates and d.pairs == 90
    rng = np.random.default_rng(3)
    a = {s: {k: float(rng.random() < 0.5) for k in range(30)} for s in range(3)}
    same = paired_difference(a, a)
    assert same is not None and (same.mean, same.low, same.high) == (0.0, 0.0, 0.0) and not same.separates
    coin = {s: {k: float(rng.random() < 0.5) for k in range(30)} for s in range(3)}
    d = paired_difference(a, coin)
    assert d is not None and d.low < d.mean < d.high and not d.separates  # two fair coins: within chance
    s = spread({0: {0: 1.0, 1: 0.0}, 1: {0: 1.0, 1: 1.0}})
    assert (
        s is not None
        and s.per_seed == (0.5, 1.0)
        and s.mean == 0.75
        and s.sd == pytest.approx(np.std([0.5, 1], ddof=1))
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (("seeds = [0]", "seeds = [0]\nbogus = 1"), "unknown keys bogus"),
        (('"hmc_hard_switch", "hmc_scratch"]', '"compliant"]'), "add a [data.compliant] table"),
        (("counts = [1, 2]", "counts = [1, 5]"), "only 2 episodes are generated"),
        (('task = "open_drawer"', 'task = "juggle"'), "task must be one of"),
        (("trials = 2", "trials = 0"), "trials must be a whole number >= 1"),
        (("steps = 3", "steps = 0"), "steps must be at least 1"),
    ],
)
def test_a_wrong_experiment_file_is_a_one_line_error(tmp_path, capsys, change, message):
    path = _write(tmp_path, TINY.replace(*change))
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_experiment(path)
    assert main(["experiment", "status", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("hmc: error:") and "\n" not in err


def test_the_repository_experiment_files_load_and_plan():
    folder = Path(__file__).resolve().parents[1] / "experiments"
    files = sorted(folder.glob("*/*.toml"))
    assert files
    for path in files:
        config = load_experiment(path)
        steps = plan_steps(config)
        evals = [s for s in steps if s.kind == "eval"]
        assert len(config.recipe.seeds) >= 3 and config.evaluation.trials >= 30
        assert {s.info["variant"] for s in evals} == set(config.variants)


def test_an_experiment_trains_under_torchrun_and_evaluates_on_ray(tmp_path):
    """The floor's distributed path: each training launched by torchrun (two processes,
    DistributedDataParallel over gloo), the demos and trials run as Ray tasks."""
    import sys

    from hmc_app.job_runner import Backend

    text = TINY.replace('variants = ["hmc", "hmc_hard_switch", "hmc_scratch"]\nsweep = ["hmc"]', 'variants = ["stiff"]')
    config = load_experiment(_write(tmp_path, text))
    launcher = f"{sys.executable} -m torch.distributed.run --standalone --nproc_per_node 2"
    run_experiment(config, backend=Backend("ray", 2), launcher=launcher, log=lambda line: None)
    steps = _by_name(config)
    assert all(s.done for s in steps.values())
    meta = json.loads((steps["train/pretrain-positionall-s0"].folder / "run" / "best" / "meta.json").read_text())
    assert meta["world_size"] == 2
    with open(steps["eval/stiff-positionall-s0"].folder / "trials.csv") as f:
        assert len(list(csv.DictReader(f))) == 2


def test_a_step_is_keyed_by_the_modules_it_runs():
    """Ground truth: the hmc_app modules Python loads for `import hmc_app.policy.train` are
    all in its key's module list (beside the packages they live in), and the page's and
    the command line's modules, which a training never runs, are not."""
    import subprocess
    import sys

    from hmc_app.code_key import imported_modules
    from hmc_app.experiment.steps import CODE

    listed = set(imported_modules(CODE["train"]))
    code = "import sys, hmc_app.policy.train; print(' '.join(m for m in sys.modules if m.startswith('hmc_app')))"
    loaded = set(
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    )
    packages = {
        m for m in loaded if (Path(__file__).resolve().parents[1] / m.replace(".", "/") / "__init__.py").is_file()
    }
    assert loaded - packages <= listed
    assert not {m for m in listed if m.startswith(("hmc_app.teleop", "hmc_app.experiment")) or m.endswith(".cli")}
    eval_modules = set(imported_modules(CODE["eval"]))
    assert {"hmc_app.sim.simulation", "hmc_app.control.meta_controller", "hmc_app.policy.rollout"} <= eval_modules


def test_the_demos_key_covers_the_task_and_script_modules_an_episode_loads():
    """Ground truth: every hmc_app module Python loads while it runs a scripted episode of
    each task (the tasks and their scripts are imported by name from registries) is in the
    demos step's module list, so a change to a task or a script remakes the demonstrations;
    and the evaluations' list holds every task."""
    import subprocess
    import sys

    from hmc_app.code_key import imported_modules
    from hmc_app.experiment.steps import CODE

    listed = set(imported_modules(CODE["demos"]))
    code = (
        "import sys\nfrom hmc_app.demos.demos import run_episode\n"
        "for t in ('wipe_table', 'lift_bottle', 'open_drawer'):\n"
        "    run_episode(t, 'multi', max_time=0.02)\n"
        "print(' '.join(m for m in sys.modules if m.startswith('hmc_app')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    loaded = set(out.split())
    packages = {
        m for m in loaded if (Path(__file__).resolve().parents[1] / m.replace(".", "/") / "__init__.py").is_file()
    }
    tasks = {"hmc_app.sim.tasks.wipe_table", "hmc_app.sim.tasks.lift_bottle", "hmc_app.sim.tasks.open_drawer"}
    assert tasks | {"hmc_app.demos.open_drawer_expert"} <= loaded
    assert loaded - packages <= listed, sorted(loaded - packages - listed)
    assert tasks <= set(imported_modules(CODE["eval"]))
