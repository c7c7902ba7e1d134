"""`hmc experiment run`: make every step of an experiment that is not made yet.

Steps run in the plan's order (`plan_steps`); a step whose folder already holds its
``done.json`` is skipped, and a step cut short resumes where it stopped:

* demos: every finished episode is a line of ``episodes.jsonl`` the moment it ends; a
  rerun runs only the seeds missing there (a half-written recording of one is removed
  first);
* dataset: built into place atomically (`build_dataset`), so it is there whole or not;
* train: ``hmc train --resume`` in the step folder, several at once as separate processes
  (each on `Recipe.threads` torch threads), launched by `launcher` (the Python of this
  environment, or e.g. ``torchrun --nproc_per_node 4``); output in ``train.log``;
* eval: trials in batches, each batch's rows written to ``trials.csv`` before the next,
  and a rerun reuses them (`evaluate(done=...)`).

After the demos and datasets, the trainings and evaluations go one training seed at a
time, so a long run cut short leaves complete seeds of the table.

Demos and evaluations run on a `Backend` (local processes or Ray).
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from hmc_app.errors import ConfigError, HmcError
from hmc_app.experiment.experiment_config import ExperimentConfig
from hmc_app.experiment.steps import DONE, Step, plan_steps
from hmc_app.job_runner import Backend, run_jobs

__all__ = ["run_experiment", "ExperimentFailed", "demo_rows", "checkpoint_of", "step_progress", "TRIAL_BATCH"]

#: Trials per variation an evaluation step runs between two writes of its trials.csv.
TRIAL_BATCH = 10
#: Episodes between two progress lines of a demos step.
PROGRESS_EVERY = 10
#: Seconds between two progress lines of the running trainings.
PROGRESS_SECONDS = 120.0

_EPISODES = "episodes.jsonl"


class ExperimentFailed(HmcError):
    """Some steps failed; the message names them and their logs."""


def _finish(step: Step, **summary) -> None:
    tmp = step.folder / (DONE + ".tmp")
    tmp.write_text(json.dumps({"key": step.key, "name": step.name, "finished": time.time(), **summary}, indent=1))
    tmp.replace(step.folder / DONE)


def _begin(step: Step) -> None:
    step.folder.mkdir(parents=True, exist_ok=True)
    (step.folder / "step.json").write_text(
        json.dumps({"name": step.name, "key": step.key, "params": step.params, "needs": list(step.needs)}, indent=1)
    )


# -- demos ------------------------------------------------------------------------------------
def _demo_job(job: tuple) -> dict:
    task, kind, variation, seed, out, camera_every, push, max_seconds, camera_process = job
    from hmc_app.demos.demos import run_episode

    try:
        r = run_episode(
            task,
            kind,
            variation,
            seed,
            out=out,
            camera_every=camera_every,
            push=push,
            max_time=max_seconds,
            camera_process=camera_process,
        )
    except HmcError as exc:  # a failed episode is a row, not the end of the step
        return {"seed": seed, "success": False, "failure": f"error: {exc}", "path": None, "duration": 0.0}
    return {
        "seed": seed,
        "success": bool(r.success),
        "failure": r.failure,
        "path": r.path,
        "duration": r.duration,
        "stages": r.stages,
    }


def demo_rows(step: Step) -> dict[int, dict]:
    """The finished episodes of a demos step, by seed."""
    path = step.folder / _EPISODES
    rows: dict[int, dict] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill
            rows[int(row["seed"])] = row
    return rows


def _run_demos(step: Step, config: ExperimentConfig, backend: Backend, log) -> None:
    d = config.data[step.info["role"]]
    p = step.params
    recordings = step.folder / "recordings"
    recordings.mkdir(parents=True, exist_ok=True)
    done = demo_rows(step)
    seeds = [d.seed + i for i in range(d.episodes) if d.seed + i not in done]
    for seed in seeds:  # a recording an interrupted run left half-written
        (recordings / f"{p['task']}_{p['experts']}_{p['variation']}_{seed:05d}.mcap").unlink(missing_ok=True)
    from hmc_app.demos.demos import camera_process_wanted

    child = camera_process_wanted("auto", backend)  # the camera beside each worker where a core is free
    jobs = [
        (p["task"], p["experts"], p["variation"], s, str(recordings), d.camera_every, d.push, d.max_seconds, child)
        for s in seeds
    ]
    log(f"  {len(done)} episodes there, {len(jobs)} to run")
    with open(step.folder / _EPISODES, "a") as f:

        def keep(row: dict) -> None:
            f.write(json.dumps(row) + "\n")
            f.flush()
            done[int(row["seed"])] = row
            if len(done) % PROGRESS_EVERY == 0 or len(done) == d.episodes:
                ok = sum(r["success"] for r in done.values())
                log(f"  {len(done)}/{d.episodes} episodes, {ok} successful")

        run_jobs(_demo_job, jobs, backend, on_result=keep)
    rows = demo_rows(step)
    _finish(step, episodes=len(rows), successes=sum(r["success"] for r in rows.values()))


# -- datasets ---------------------------------------------------------------------------------
def _episodes_for(step: Step, steps: dict[str, Step], config: ExperimentConfig) -> list[Path]:
    """The recordings of a dataset step: episode i of each variation in turn, i = 0, 1, ...;
    only the successful ones with `successful_only`; the first `count`."""
    d = config.data[step.info["role"]]
    per_variation = [(steps[n].folder / "recordings", demo_rows(steps[n])) for n in step.needs]
    files = []
    for i in range(d.episodes):
        for folder, rows in per_variation:
            row = rows.get(d.seed + i)
            if row is None or row.get("path") is None or (d.successful_only and not row["success"]):
                continue
            files.append(folder / Path(row["path"]).name)  # where the work folder is now
    count = step.params["count"]
    if count is not None and len(files) < count:
        which = "successful episodes" if d.successful_only else "recorded episodes"
        raise ConfigError(
            f"[data.{d.role}]: a dataset of {count} episodes was asked for but there are {len(files)} {which} "
            f"of {d.total_episodes}: raise episodes"
        )
    return files if count is None else files[:count]


def _run_dataset(step: Step, steps: dict[str, Step], config: ExperimentConfig, backend: Backend, log) -> None:
    from hmc_app.dataset.build import build_dataset

    files = _episodes_for(step, steps, config)
    if not files:
        raise ConfigError(f"{step.name}: no episodes to build from")
    log(f"  {len(files)} episodes")
    build_dataset(
        files,
        step.folder / "dataset",
        position_only=step.params["position_only"],
        overwrite=True,
        workers=backend.workers if backend.name == "local" else 1,
    )
    _finish(step, episodes=[str(f) for f in files])


# -- trainings --------------------------------------------------------------------------------
def checkpoint_of(step: Step) -> Path:
    """The checkpoint a training step's evaluations play (its recipe's rule: best or last)."""
    return step.folder / "run" / step.params["checkpoint"]


def _train_command(step: Step, steps: dict[str, Step], launcher: str, threads: int) -> list[str]:
    dataset = steps[step.info["dataset"]].folder / "dataset"
    cmd = [*shlex.split(launcher), "-m", "hmc_app.cli", "train", "--dataset", str(dataset)]
    cmd += ["--out", str(step.folder / "run"), "--resume", "--quiet", f"--threads={threads}", *step.params["args"]]
    if step.info["init"] is not None:
        cmd += ["--init", str(checkpoint_of(steps[step.info["init"]]))]
    if step.info["norm"] is not None:
        cmd += ["--normalize-with", str(steps[step.info["norm"]].folder / "dataset")]
    return cmd


def _run_trainings(todo: list[Step], steps: dict[str, Step], launcher: str, parallel: int, threads: int, log):
    """Run training steps, up to `parallel` at once, each once the steps it reads are done;
    returns the names of those that failed."""
    pending = list(todo)
    running: dict[str, tuple[subprocess.Popen, object]] = {}
    failed: list[str] = []
    try:
        _train_loop(pending, running, failed, steps, launcher, parallel, threads, log)
    finally:  # interrupted: stop the runs; each resumes from its last checkpoint next time
        for proc, out in running.values():
            proc.terminate()
            proc.wait()
            out.close()  # type: ignore[attr-defined]
    return failed


def _training_progress(step: Step) -> str:
    """ "step k of N, validation loss v" from a running training's log.jsonl."""
    path = step.folder / "run" / "log.jsonl"
    try:
        lines = path.read_text().splitlines()
        last = json.loads(lines[-1])
    except (OSError, IndexError, json.JSONDecodeError):
        return "starting"
    val = [json.loads(x).get("val_loss") for x in lines if '"val_loss"' in x]
    steps = next((a.split("=", 1)[1] for a in step.params["args"] if a.startswith("--steps=")), "?")
    tail = f", validation loss {val[-1]:.4f}" if val and val[-1] is not None else ""
    return f"step {last.get('step')} of {steps}{tail}"


def step_progress(step: Step) -> str:
    """How far a started step has got: episodes recorded, training step, trials made."""
    if step.kind == "demos":
        return f"{len(demo_rows(step))} episodes recorded"
    if step.kind == "train":
        return _training_progress(step)
    if step.kind == "eval" and (step.folder / "trials.csv").is_file():
        from hmc_app.policy.evaluate import read_trials

        return f"{len(read_trials(step.folder / 'trials.csv'))} trials made"
    return "started"


def _train_loop(pending, running, failed, steps, launcher, parallel, threads, log) -> None:
    shown = time.monotonic()
    while pending or running:
        if running and time.monotonic() - shown > PROGRESS_SECONDS:
            shown = time.monotonic()
            for name in running:
                log(f"  {name}: {_training_progress(steps[name])}")
        for step in list(pending):
            if len(running) >= parallel:
                break
            open_needs = [n for n in step.needs if not steps[n].done]
            coming = {s.name for s in pending} | set(running)
            if any(n in failed or n not in coming for n in open_needs):
                pending.remove(step)
                failed.append(step.name)
                log(f"skip  {step.name}: a step it reads was not made")
                continue
            if open_needs:
                continue
            pending.remove(step)
            _begin(step)
            out = open(step.folder / "train.log", "a")
            cmd = _train_command(step, steps, launcher, threads)
            out.write("$ " + shlex.join(cmd) + "\n")
            out.flush()
            log(f"train {step.name} -> {step.folder}/run (log: {step.folder}/train.log)")
            running[step.name] = (subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT), out)
        time.sleep(0.5)
        for name, (proc, out) in list(running.items()):
            if proc.poll() is None:
                continue
            out.close()  # type: ignore[attr-defined]
            del running[name]
            step = steps[name]
            if proc.returncode == 0 and checkpoint_of(step).is_dir():
                from hmc_app.policy.evaluate import weights_fingerprint

                _finish(step, checkpoint=str(checkpoint_of(step)), weights=weights_fingerprint(checkpoint_of(step)))
                log(f"done  {name}")
            else:
                failed.append(name)
                log(f"FAILED {name} (exit {proc.returncode}); see {step.folder}/train.log")


# -- evaluations ------------------------------------------------------------------------------
def _run_eval(step: Step, steps: dict[str, Step], backend: Backend, log) -> None:
    from hmc_app.policy.evaluate import Variant, evaluate, read_trials, write_tables

    p = step.params
    train = steps[step.info["train"]]
    variant = Variant(step.info["variant"], str(checkpoint_of(train)), p["routing"])
    trials_csv = step.folder / "trials.csv"
    rows = read_trials(trials_csv) if trials_csv.is_file() else []
    for n in range(min(TRIAL_BATCH, p["trials"]), p["trials"] + TRIAL_BATCH, TRIAL_BATCH):
        n = min(n, p["trials"])
        rows = evaluate(
            [variant],
            [p["task"]],
            p["variations"],
            trials=n,
            seed0=p["seed0"],
            max_seconds=p["max_seconds"],
            execute=p["execute"],
            done=rows,
            backend=backend,
            progress=False,
        )
        write_tables(rows, step.folder)
        log(f"  {n}/{p['trials']} trials per variation: {sum(r['success'] for r in rows)}/{len(rows)} succeeded")
        if n == p["trials"]:
            break
    _finish(step, trials=len(rows), successes=sum(r["success"] for r in rows))


# -- the whole run ----------------------------------------------------------------------------
def run_experiment(
    config: ExperimentConfig,
    *,
    backend: Backend | None = None,
    launcher: str | None = None,
    parallel: int | None = None,
    only: Callable[[Step], bool] | None = None,
    log: Callable[[str], None] = print,
) -> list[Step]:
    """Make every step of `config` not made yet (those `only` accepts, default all);
    returns the plan. Trainings run `parallel` at a time (default: the backend's workers)
    through `launcher` (default: this Python). Raises `ExperimentFailed` naming the steps
    that failed after running all it could."""
    backend = backend or Backend()
    steps_list = plan_steps(config)
    steps = {s.name: s for s in steps_list}
    wanted = [s for s in steps_list if only is None or only(s)]
    todo = [s for s in wanted if not s.done]
    log(f"{config.name}: {len(steps_list)} steps, {len(steps_list) - len(todo)} made, {len(todo)} to make")
    failed: list[str] = []
    for kind in ("demos", "dataset"):
        for step in [s for s in todo if s.kind == kind]:
            if any(not steps[n].done for n in step.needs):
                failed.append(step.name)
                continue
            log(f"{kind:<5} {step.name} -> {step.folder}")
            _begin(step)
            if kind == "demos":
                _run_demos(step, config, backend, log)
            else:
                _run_dataset(step, steps, config, backend, log)
    # Training seed by training seed, its trainings then its evaluations, so that a run
    # cut short leaves whole seeds of the table rather than every training and no trial.
    for seed in config.recipe.seeds:
        trainings = [s for s in todo if s.kind == "train" and s.info["seed"] == seed]
        if trainings:
            failed += _run_trainings(
                trainings,
                steps,
                launcher or shlex.quote(sys.executable),
                parallel or backend.workers,
                config.recipe.threads,
                log,
            )
        for step in [s for s in todo if s.kind == "eval" and s.info["seed"] == seed]:
            if any(not steps[n].done for n in step.needs):
                failed.append(step.name)
                continue
            log(f"eval  {step.name} -> {step.folder}/trials.csv")
            _begin(step)
            _run_eval(step, steps, backend, log)
    if failed:
        raise ExperimentFailed(f"{len(failed)} steps not made: {', '.join(failed)}")
    log(f"{config.name}: every step made; the tables: hmc experiment report")
    return steps_list
