"""Training on a real (tiny) dataset built from recorded sessions: stages, freezing,
resuming, and two-process DistributedDataParallel."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from hmc_app.dataset import build_dataset, load_dataset
from hmc_app.errors import ConfigError
from hmc_app.policy.checkpoint import load_policy
from hmc_app.policy.config import model_config
from hmc_app.policy.train import TrainConfig, train
from tests.test_dataset import _position, _record, _switching

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("train_recordings")
    files = [
        _record(folder, "switching", "lift_bottle", _switching),
        _record(folder, "position", "wipe_table", _position),
    ]
    out = tmp_path_factory.mktemp("train_data") / "ds"
    build_dataset(files, out, rate=25, image_size=32, chunk=4)
    return out


def _cfg(dataset, out, **kw) -> TrainConfig:
    base: dict[str, Any] = dict(
        dataset=str(dataset),
        out=str(out),
        steps=30,
        batch_size=8,
        lr=1e-3,
        val_every=10,
        save_every=10,
        threads=1,
        quiet=True,
        val_fraction=0.0,
    )
    base.update(kw)
    return TrainConfig(**base)


def test_pretraining_changes_only_the_trunk_position_and_wbc_heads(dataset, tmp_path):
    run = train(_cfg(dataset, tmp_path / "pre", stage="pretrain", steps=5), model_config("tiny"))
    trained = load_policy(run / "last")
    torch.manual_seed(0)
    # The same initialisation as the run's (it seeds torch with the run's seed first).
    from hmc_app.policy.hmc_policy import HMCPolicy
    from hmc_app.policy.train import policy_config_for

    torch.manual_seed(0)
    fresh = HMCPolicy(policy_config_for(load_dataset(dataset), model_config("tiny")))
    changed = {n for n, p in trained.named_parameters() if not torch.equal(p, dict(fresh.named_parameters())[n])}
    assert any(n.startswith("trunk.") for n in changed) and any(n.startswith("experts.0.") for n in changed)
    assert any(n.startswith("wbc.") for n in changed)
    frozen = [
        n for n in dict(fresh.named_parameters()) if n.startswith(("experts.1.", "experts.2.", "experts.3.", "router."))
    ]
    assert frozen and not (set(frozen) & changed)


def test_finetuning_from_pretraining_lowers_the_loss_and_resumes(dataset, tmp_path):
    pre = train(_cfg(dataset, tmp_path / "pre", stage="pretrain", steps=10), model_config("tiny"))
    run = train(
        _cfg(dataset, tmp_path / "ft", stage="finetune", init=str(pre / "last"), steps=60), model_config("tiny")
    )
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert np.mean([r["loss"] for r in log[-10:]]) < np.mean([r["loss"] for r in log[:10]])
    assert {"action_l1", "router_kl", "wbc_l1", "samples_per_s"} <= set(log[0])
    train(
        _cfg(dataset, tmp_path / "ft", stage="finetune", init=str(pre / "last"), steps=70, resume=True),
        model_config("tiny"),
    )
    log2 = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log2[-10:]] == list(range(61, 71))
    assert json.loads((run / "last" / "meta.json").read_text())["step"] == 70


def test_a_cosine_schedule_takes_every_group_from_its_lr_down_to_one_percent(dataset, tmp_path):
    from hmc_app.policy.train import COSINE_FLOOR

    pre = train(_cfg(dataset, tmp_path / "pre", stage="pretrain", steps=3), model_config("tiny"))
    run = train(
        _cfg(
            dataset,
            tmp_path / "ft",
            stage="finetune",
            init=str(pre / "last"),
            steps=20,
            lr_schedule="cosine",
            trunk_lr_scale=0.1,
        ),
        model_config("tiny"),
    )
    lrs = [json.loads(line)["lr"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-3 * COSINE_FLOOR)
    assert all(b <= a for a, b in zip(lrs, lrs[1:])) and lrs[10] == pytest.approx(
        1e-3 * (1 + COSINE_FLOOR) / 2, rel=0.1
    )
    groups = json.loads((run / "last" / "train_state.json").read_text())["param_groups"]
    # what the optimizer last stepped with: the heads at the floor, the trunk at a tenth of it
    assert sorted(g["lr"] for g in groups) == pytest.approx([1e-3 * COSINE_FLOOR * 0.1, 1e-3 * COSINE_FLOOR])
    constant = train(_cfg(dataset, tmp_path / "c", stage="scratch", steps=3), model_config("tiny"))
    assert {json.loads(line)["lr"] for line in (constant / "log.jsonl").read_text().splitlines()} == {1e-3}
    with pytest.raises(ConfigError, match="lr_schedule"):
        _cfg(dataset, tmp_path / "x", lr_schedule="linear")


def test_two_process_ddp_training_runs_on_cpu(dataset, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "0" if False else "29517",
        "-m",
        "hmc_app.cli",
        "train",
        "--dataset",
        str(dataset),
        "--out",
        str(tmp_path / "ddp"),
        "--stage",
        "scratch",
        "--size",
        "tiny",
        "--steps",
        "6",
        "--batch-size",
        "4",
        "--val-every",
        "3",
        "--save-every",
        "3",
        "--threads",
        "1",
        "--quiet",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    meta = json.loads((tmp_path / "ddp" / "last" / "meta.json").read_text())
    assert meta["world_size"] == 2 and meta["step"] == 6
    assert result.stdout.count("trained:") == 1  # rank 0 reports, once
    load_policy(tmp_path / "ddp" / "last")


def test_the_cli_refuses_finetuning_without_a_pretrained_checkpoint(dataset, tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hmc_app.cli",
            "train",
            "--dataset",
            str(dataset),
            "--out",
            str(tmp_path / "x"),
            "--stage",
            "finetune",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "needs --init" in result.stderr and "Traceback" not in result.stderr


def test_a_policy_rollout_completes_an_episode_and_eval_writes_the_tables(dataset, tmp_path):
    from hmc_app.policy.evaluate import Variant, evaluate, write_tables
    from hmc_app.policy.rollout import run_rollout

    run = train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=5), model_config("tiny"))
    policy = load_policy(run / "best")
    r = run_rollout(policy, "lift_bottle", seed=3, max_seconds=0.6)
    assert r.duration >= 0.59 and r.inference_ms > 0 and "contact_both" in r.stages
    results = evaluate(
        [Variant("tiny", str(run / "best")), Variant("tiny_argmax", str(run / "best"), "argmax")],
        ["open_drawer"],
        ["seen"],
        trials=1,
        max_seconds=0.3,
        progress=False,
    )
    paths = write_tables(results, tmp_path / "tables")
    text = paths["table_seen_unseen"].read_text()
    assert "| tiny |" in text and "| tiny_argmax |" in text and (tmp_path / "tables" / "trials.csv").is_file()
    assert "Drawer Seen Insert" in text and "Lift Bottle" not in text  # the columns of the tasks evaluated
    # Resuming reuses matching trials from trials.csv (a marked row comes back as it was) and
    # runs the ones that do not match (another time cap).
    from hmc_app.policy.evaluate import read_trials

    rows = read_trials(tmp_path / "tables" / "trials.csv")
    assert [(r["variant"], r["seed"], r["stages"]) for r in rows] == [
        (r["variant"], r["seed"], r["stages"]) for r in results
    ]
    assert [r["metrics"] for r in rows] == [r["metrics"] for r in results] and "opening" in rows[0]["metrics"]
    rows[0]["failure"] = "marked"
    again = evaluate(
        [Variant("tiny", str(run / "best")), Variant("tiny_argmax", str(run / "best"), "argmax")],
        ["open_drawer"],
        ["seen"],
        trials=1,
        max_seconds=0.3,
        progress=False,
        done=rows,
    )
    assert again[0]["failure"] == "marked" and again[1] is rows[1]
    other = evaluate(
        [Variant("tiny", str(run / "best"))],
        ["open_drawer"],
        ["seen"],
        trials=1,
        max_seconds=0.2,
        progress=False,
        done=rows,
    )
    assert other[0]["failure"] != "marked" and other[0]["duration"] < 0.25
    # Writing one variant's re-run into the folder keeps the other trials in trials.csv; the
    # tables show what was evaluated.
    write_tables(other, tmp_path / "tables", keep=rows)
    kept = read_trials(tmp_path / "tables" / "trials.csv")
    assert [(r["variant"], r["max_seconds"]) for r in kept] == [("tiny", 0.2), ("tiny", 0.3), ("tiny_argmax", 0.3)]
    assert "tiny_argmax" not in (tmp_path / "tables" / "table_seen_unseen.md").read_text()
    # A checkpoint retrained in place (other weights, same path) is evaluated afresh; training
    # into a folder that holds a run needs --resume (or the old run removed first).
    with pytest.raises(ConfigError, match="already holds a training run"):
        train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=6, seed=1), model_config("tiny"))
    shutil.rmtree(tmp_path / "run")
    train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=6, seed=1), model_config("tiny"))
    fresh = evaluate(
        [Variant("tiny", str(run / "best"))],
        ["open_drawer"],
        ["seen"],
        trials=1,
        max_seconds=0.3,
        progress=False,
        done=rows,
    )
    assert fresh[0]["failure"] != "marked" and fresh[0]["weights_sha256"] != rows[0]["weights_sha256"]


def test_the_act_baselines_and_position_routing_train_and_drive_the_controller(dataset, tmp_path):
    """ACT vanilla (one head, position-only pretraining: routed to the position expert) and
    ACT meta (one head for every field, hard mode switch) train on the real dataset, keep
    their routing in the checkpoint, and drive a real session with it."""
    from hmc_app.policy.rollout import PolicyOperator
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    act = model_config("tiny").replace(single_head=True)
    vanilla = load_policy(train(_cfg(dataset, tmp_path / "act_vanilla", stage="pretrain", steps=5), act) / "last")
    meta = load_policy(
        train(_cfg(dataset, tmp_path / "act_meta", stage="scratch", steps=5, router="argmax"), act) / "last"
    )
    assert vanilla.config.single_head and vanilla.config.router == "position" and len(vanilla.experts) == 1
    assert meta.config.router == "argmax"
    ds = load_dataset(dataset)
    sample = ds[0]
    image, proprio = torch.tensor(sample["image"][None]), torch.tensor(sample["proprio"][None])
    for policy in (vanilla, meta):
        out = policy.predict_chunk(image, proprio)
        w = out["weights"][0].numpy()
        assert np.allclose(w.sum(-1), 1.0) and set(np.unique(w)) <= {0.0, 1.0}
        # the single head's action stands for every expert's profile
        assert out["expert_actions"].shape[1] == 4 and torch.equal(
            out["expert_actions"][:, 0], out["expert_actions"][:, 3]
        )
    assert np.allclose(vanilla.predict_chunk(image, proprio)["weights"][0].numpy(), [1, 0, 0, 0])
    session = ControlSession(Simulation("lift_bottle", seed=1), camera_every=20)
    op = PolicyOperator(vanilla, session)
    for _ in range(60):
        rec = op.step()
    assert rec.command is not None
    assert np.allclose(op.last_weights, [1, 0, 0, 0]) and np.allclose(rec.command.weights, [1, 0, 0, 0])
    assert np.isfinite(rec.motor.tau_ff).all()


def test_finetuning_gives_the_fields_pretraining_never_saw_the_finetuning_datas_scale(tmp_path):
    """Pretraining on position-only data never sees the impedance gains: fine-tuning must
    take their statistics from its own data (else a 150 N/m stiffness is learnt in raw units
    and the policy commands a fraction of it), and keep the pretrained scale elsewhere."""
    from tests.test_dataset import _record

    folder = tmp_path / "rec"
    folder.mkdir()
    files = [_record(folder, "switching", "lift_bottle", _switching)]
    build_dataset(files, tmp_path / "pos", rate=25, image_size=32, chunk=4, position_only=True)
    build_dataset(files, tmp_path / "multi", rate=25, image_size=32, chunk=4)
    pre = load_policy(
        train(_cfg(tmp_path / "pos", tmp_path / "pre", stage="pretrain", steps=3), model_config("tiny")) / "last"
    )
    ft = load_policy(
        train(
            _cfg(tmp_path / "multi", tmp_path / "ft", stage="finetune", init=str(tmp_path / "pre" / "last"), steps=3),
            model_config("tiny"),
        )
        / "last"
    )
    ds = load_dataset(tmp_path / "multi")
    stiff = ds.layout["cartesian_impedance.stiffness"].slice
    shared = ds.layout["palm_position"].slice
    assert not pre.action_stats_valid[stiff].any() and ft.action_stats_valid[stiff].all()
    assert torch.equal(ft.action_mean[shared], pre.action_mean[shared])
    # What the fine-tuned policy commands where the Cartesian expert applied: the data's 150 N/m.
    i = int(np.flatnonzero(ds.arrays["action_mask"][:, stiff.start])[0])
    s = ds[i]
    out = ft.predict_chunk(torch.tensor(s["image"][None]), torch.tensor(s["proprio"][None]))
    predicted = out["expert_actions"][0, 2, 0, stiff].numpy()
    assert np.allclose(predicted, s["action"][stiff], rtol=0.05), (predicted, s["action"][stiff])


def test_the_policy_operator_owns_its_camera_frames_and_never_predicts_from_a_blank_image(dataset, tmp_path):
    """The operator asks the session for its own frames (one per prediction; one per action
    for the page's late operator thread) and withdraws the request on close; before the
    first frame it holds the posture and refuses to act; its first chunk sees the scene."""
    from hmc_app.errors import HmcError
    from hmc_app.policy.rollout import PolicyOperator
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    policy = load_policy(
        train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=2), model_config("tiny")) / "last"
    )
    session = ControlSession(Simulation("lift_bottle", seed=2), camera_every=0)
    session.request_camera("recording", 50)
    op = PolicyOperator(policy, session)
    assert session.camera_requests == {"recording": 50, "policy": 20 * op.execute}
    assert not op.has_image and op.observe(None)["image"].numpy().max() == 0
    with pytest.raises(HmcError, match="no head-camera frame"):
        op.act(None)
    held = op.step()  # tick 0: held, and its record carries the first frame
    assert held.tick == 0 and held.state.rgb is not None and not op.inference_seconds
    assert op.has_image and held.command is not None and np.array_equal(held.command.weights, [0, 1, 0, 0])
    op.step()
    assert len(op.inference_seconds) == 1 and op.image_ages[-1] == 0
    image = op.observe(session.last)["image"].numpy()
    assert image.std() > 5 and image.shape == (policy.config.image_size,) * 2 + (3,)
    op.close()
    assert session.camera_requests == {"recording": 50} and op.watch not in session.listeners
    late = PolicyOperator(policy, session, camera_owner="page", frame_every_action=True)
    assert session.camera_requests == {"recording": 50, "page": 20}
    late.close()


def test_an_operator_that_sees_ticks_late_still_acts_at_the_policy_rate(dataset, tmp_path):
    """The page's operator thread sees the session every few ticks, not on the ticks the
    actions fall due: the actions stay on the 25 Hz grid of the first one (a late action
    does not delay the next), so the policy's chunk plays at the speed it was trained at."""
    from hmc_app.policy.rollout import PolicyOperator
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    policy = load_policy(
        train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=2), model_config("tiny")) / "last"
    )
    session = ControlSession(Simulation("lift_bottle", seed=2))
    op = PolicyOperator(policy, session, frame_every_action=True)
    session.command(session.hold_command())
    acted = []
    for _ in range(1000):
        rec = session.step()
        if rec.tick % 15 == 0 and op.has_image and op.due(rec):  # it looks every 15 ticks (30 ms)
            session.command(op.act(rec))
            acted.append(rec.tick)
    assert len(acted) == 1000 // op.ticks_per_action  # 50 actions in 2 s: 25 Hz (one per 30 ms would be 34)
    assert max(np.diff(acted)) < 2 * op.ticks_per_action


def test_the_shipped_policy_lifts_and_holds_the_bottle():
    """models/hmc_lift_bottle plays out of the box: one unseen trial, judged by the task's
    own success checker (bottle 10 cm up for 3 s, from the simulator's ground truth)."""
    from pathlib import Path

    from hmc_app.policy.rollout import run_rollout

    policy = load_policy(Path(__file__).resolve().parents[1] / "models" / "hmc_lift_bottle")
    assert policy.config.router == "soft" and not policy.config.single_head
    r = run_rollout(policy, "lift_bottle", variation="unseen", seed=1003, max_seconds=12)
    assert r.success and r.stages["held"], r


def test_the_shipped_drawer_policy_opens_the_drawer():
    """models/hmc_open_drawer plays out of the box: one seen trial, judged by the task's own
    checker (the drawer's slide joint at least 20 cm open, from the simulator)."""
    from pathlib import Path

    from hmc_app.policy.rollout import run_rollout

    policy = load_policy(Path(__file__).resolve().parents[1] / "models" / "hmc_open_drawer")
    assert policy.config.time_input and policy.config.router == "soft"
    r = run_rollout(policy, "open_drawer", variation="seen", seed=1001, max_seconds=12)
    assert r.success and r.stages["pulled"] and r.metrics["opening"] >= 0.2, r


def test_the_shipped_wipe_policy_wipes_the_table():
    """models/hmc_scratch_wipe_table plays out of the box: one seen trial, judged by the
    task's own checker (at least 90 % of the marker cells erased by hand contact in the
    force band while sliding, from the simulator's contacts)."""
    from pathlib import Path

    from hmc_app.policy.rollout import run_rollout

    policy = load_policy(Path(__file__).resolve().parents[1] / "models" / "hmc_scratch_wipe_table")
    assert policy.config.time_input and policy.config.time_token == 8
    r = run_rollout(policy, "wipe_table", variation="seen", seed=1008, max_seconds=22)
    assert r.success and r.metrics["erased_fraction"] >= 0.9 and r.failure is None, r


@pytest.mark.parametrize("time_token", [0, 8])
def test_a_time_input_policy_observes_the_episode_time(dataset, tmp_path, time_token):
    """--time-input: the last proprioception entry is the time since the episode's first
    sample (training, with that time's statistics) or since the policy started (rollout),
    and the prediction depends on it (with and without the Fourier time token)."""
    from hmc_app.policy.rollout import PolicyOperator
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    ds = load_dataset(dataset)
    policy = load_policy(
        train(
            _cfg(dataset, tmp_path / "run", stage="scratch", steps=2),
            model_config("tiny").replace(time_input=True, time_token=time_token),
        )
        / "last"
    )
    assert policy.config.time_token == time_token
    assert policy.config.time_input and policy.config.proprio_dim == ds.arrays["proprio"].shape[1] + 1
    t = np.concatenate([ds.arrays["time"][e["start"] : e["end"]] - ds.arrays["time"][e["start"]] for e in ds.episodes])
    assert float(policy.proprio_mean[-1]) == pytest.approx(t.mean(), rel=1e-5)
    assert float(policy.proprio_std[-1]) == pytest.approx(t.std(), rel=1e-4)

    session = ControlSession(Simulation("lift_bottle", seed=2), camera_every=0)
    for _ in range(50):
        session.step()
    op = PolicyOperator(policy, session)
    assert float(op.observe(None)["proprio"][-1]) == 0.0  # the first observation, as a dataset's first sample
    for _ in range(100):
        op.step()
    obs = op.observe(session.last)  # the state read at the start of the 100th tick
    assert float(obs["proprio"][-1]) == pytest.approx(99 * session.sim.control_dt, abs=1e-6)
    later = dict(obs, proprio=obs["proprio"].clone())
    later["proprio"][-1] = 10.0
    with torch.no_grad():
        a = policy.predict_chunk(obs["image"][None], obs["proprio"][None])["action"]
        b = policy.predict_chunk(later["image"][None], later["proprio"][None])["action"]
    assert not torch.allclose(a, b)


def test_random_shift_augmentation_translates_each_training_image_within_the_bound(dataset, tmp_path):
    """--augment-shift K: every training image is its sample's camera frame moved by at most K
    pixels (found by search against the stored frame), not all by the same offset; the
    labels are untouched and a run trains with it."""
    from hmc_app.policy.train import make_batch

    ds = load_dataset(dataset)
    idx = np.arange(min(8, len(ds)))
    exclude = np.zeros(ds.layout.size, dtype=bool)
    plain = make_batch(ds, idx, exclude=exclude)
    moved = make_batch(ds, idx, exclude=exclude, shift=3, rng=np.random.default_rng(0))
    k, h = 3, plain["image"].shape[1]
    offsets = set()
    for a, b in zip(plain["image"].numpy(), moved["image"].numpy()):
        padded = np.pad(a, ((k, k), (k, k), (0, 0)), mode="edge")
        hits = [
            (dy, dx)
            for dy in range(2 * k + 1)
            for dx in range(2 * k + 1)
            if np.array_equal(padded[dy : dy + h, dx : dx + h], b)
        ]
        assert hits, "an augmented image is not a shift of its frame"
        offsets.add(hits[0])
    assert len(offsets) > 1 and any(o != (k, k) for o in offsets)
    for key in ("action", "proprio", "router_target", "wbc"):
        assert torch.equal(plain[key], moved[key])
    run = train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=3, augment_shift=2), model_config("tiny"))
    assert (run / "last" / "model.safetensors").is_file()
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hmc_app.cli",
            "train",
            "--dataset",
            str(dataset),
            "--out",
            str(tmp_path / "r"),
            "--stage",
            "scratch",
            "--augment-shift",
            "-2",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "augment_shift must be" in result.stderr and "Traceback" not in result.stderr


def test_proprio_noise_perturbs_the_proprioception_but_not_the_clock_or_the_labels(dataset, tmp_path):
    """--proprio-noise S: each training sample's proprioception gets Gaussian noise of S of
    the model's standard deviations per entry, the episode time none; labels are untouched
    and a run trains with it; a bad S is one line."""
    from hmc_app.policy.train import dataset_normalization, make_batch

    ds = load_dataset(dataset)
    idx = np.arange(min(64, len(ds)))
    exclude = np.zeros(ds.layout.size, dtype=bool)
    noise = 0.5 * dataset_normalization(ds, time_input=True)["proprio"][1]
    noise[-1] = 0.0
    plain = make_batch(ds, idx, exclude=exclude, time_input=True)
    noisy = make_batch(ds, idx, exclude=exclude, time_input=True, noise=noise, rng=np.random.default_rng(0))
    z = (noisy["proprio"] - plain["proprio"]).numpy()
    assert np.array_equal(z[:, -1], np.zeros(len(idx)))
    varied = noise > 0
    assert varied[:-1].sum() > 40 and abs(float((z[:, varied] / noise[varied]).std()) - 1.0) < 0.05
    assert np.array_equal(z[:, ~varied], np.zeros((len(idx), int((~varied).sum()))))
    for key in ("action", "image", "router_target", "wbc"):
        assert torch.equal(plain[key], noisy[key])
    run = train(
        _cfg(dataset, tmp_path / "run", stage="scratch", steps=3, proprio_noise=0.5),
        model_config("tiny").replace(time_input=True),
    )
    assert (run / "last" / "model.safetensors").is_file()
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hmc_app.cli",
            "train",
            "--dataset",
            str(dataset),
            "--out",
            str(tmp_path / "r"),
            "--stage",
            "scratch",
            "--proprio-noise",
            "-1",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "proprio_noise must be" in result.stderr and "Traceback" not in result.stderr
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hmc_app.cli",
            "train",
            "--dataset",
            str(dataset),
            "--out",
            str(tmp_path / "r"),
            "--stage",
            "scratch",
            "--time-input",
            "--time-frequencies",
            "20",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "--time-frequencies must be" in result.stderr and "Traceback" not in result.stderr


def test_the_cli_takes_a_repeated_time_input_on_resume_and_refuses_one_that_differs(dataset, tmp_path):
    """finetune and --resume keep the checkpoint's time input: the run's own flags may be
    given again (a user re-running the command with --resume), other ones are refused."""

    def cli(*args):
        return subprocess.run(
            [
                sys.executable,
                "-m",
                "hmc_app.cli",
                "train",
                "--dataset",
                str(dataset),
                "--quiet",
                "--size",
                "tiny",
                "--val-every",
                "2",
                "--save-every",
                "2",
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )

    run = tmp_path / "run"
    first = cli("--out", str(run), "--stage", "scratch", "--steps", "2", "--time-input")
    assert first.returncode == 0, first.stderr
    again = cli("--out", str(run), "--stage", "scratch", "--steps", "4", "--time-input", "--resume")
    assert again.returncode == 0, again.stderr
    assert json.loads((run / "last" / "meta.json").read_text())["step"] == 4
    assert load_policy(run / "last").config.time_token == 8
    other = cli(
        "--out", str(run), "--stage", "scratch", "--steps", "6", "--time-input", "--time-frequencies", "4", "--resume"
    )
    assert other.returncode == 2 and "time token of 8 frequencies" in other.stderr and "Traceback" not in other.stderr
    plain = train(_cfg(dataset, tmp_path / "plain", stage="pretrain", steps=2), model_config("tiny"))
    ft = cli(
        "--out",
        str(tmp_path / "ft"),
        "--stage",
        "finetune",
        "--init",
        str(plain / "last"),
        "--steps",
        "2",
        "--time-input",
    )
    assert ft.returncode == 2 and "trained without the time input" in ft.stderr and "Traceback" not in ft.stderr
    assert not (tmp_path / "ft").exists()


def test_a_rollout_starts_with_one_held_tick_so_the_first_observation_has_the_force_estimate(dataset, tmp_path):
    """A dataset's first sample carries the force estimator's first estimate; a policy's
    first observation must too (zeros there sent a wipe policy's first chunk astray)."""
    from hmc_app.policy.rollout import PolicyOperator
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    policy = load_policy(
        train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=2), model_config("tiny")) / "last"
    )
    session = ControlSession(Simulation("wipe_table", seed=2), camera_every=0)
    op = PolicyOperator(policy, session)
    first = op.step()
    assert first.tick == 0 and not op.inference_seconds  # held, the policy has not acted yet
    assert np.abs(first.palm_wrench_estimate).max() > 0.1
    op.step()
    assert len(op.inference_seconds) == 1  # it acts on the first tick's record
    obs = op.observe(first)
    assert np.allclose(obs["proprio"][-12:].numpy(), first.palm_wrench_estimate.ravel(), atol=1e-5)


@pytest.mark.parametrize("playing", [{}, {"execute": 2}, {"ensemble": 0.01}])
def test_every_rollout_chunk_is_predicted_from_a_camera_frame_of_its_own_tick(dataset, tmp_path, playing):
    """As in a dataset sample (the latest frame at or before its tick, recorded at the policy
    rate), the frame a rollout's policy predicts from is of the tick it predicts at, whether
    it plays whole chunks, part of them or ensembles them; the frame is the scene's."""
    from hmc_app.dataset import resize_image
    from hmc_app.policy.rollout import rollout_operator
    from hmc_app.sim.simulation import Simulation

    policy = load_policy(
        train(_cfg(dataset, tmp_path / "run", stage="scratch", steps=2), model_config("tiny")) / "last"
    )
    op = rollout_operator(policy, Simulation("lift_bottle", seed=2), **playing)
    seen = []
    predict = policy.predict_chunk

    def noting_predict(image, proprio):
        assert op.session.last is not None
        seen.append((op.session.last.tick, image[0].numpy().copy()))
        return predict(image, proprio)

    policy.predict_chunk = noting_predict
    frames = {}
    op.session.listeners.append(lambda rec: rec.state.rgb is not None and frames.setdefault(rec.tick, rec.state.rgb))
    acts = 3 * policy.config.chunk + 1
    for _ in range(2 + (acts - 1) * op.ticks_per_action):  # the held tick, then `acts` actions
        op.step()
    per_prediction = {"execute": 2, "ensemble": 1}.get(next(iter(playing), ""), policy.config.chunk)
    expected = -(-acts // per_prediction)
    assert len(seen) == len(op.image_ages) == expected and set(op.image_ages) == {0}
    for tick, image in seen:
        assert np.array_equal(image, resize_image(frames[tick], policy.config.image_size))


def test_the_cli_refuses_ensembling_with_execute_in_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "hmc_app.cli",
            "rollout",
            "--checkpoint",
            str(tmp_path),
            "--ensemble",
            "0.01",
            "--execute",
            "4",
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "does not combine with --execute" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_rollout_max_seconds_caps_the_episode_and_refuses_a_bad_cap():
    """`hmc rollout --max-seconds`: the shipped bottle policy, stopped after 1 s of simulated
    time, has not lifted the bottle yet (the task's own limit would let it succeed)."""
    base = [
        sys.executable,
        "-m",
        "hmc_app.cli",
        "rollout",
        "--checkpoint",
        str(Path(__file__).resolve().parent.parent / "models" / "hmc_lift_bottle"),
        "--task",
        "lift_bottle",
        "--seed",
        "5",
    ]
    result = subprocess.run([*base, "--max-seconds", "1"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "success=no" in result.stdout and "lifted=no" in result.stdout and "after 1.0 s" in result.stdout
    bad = subprocess.run([*base, "--max-seconds", "-2"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "--max-seconds must be" in bad.stderr and "Traceback" not in bad.stderr


def test_table_one_gives_the_wipes_mean_erased_fraction():
    from hmc_app.policy.evaluate import table_seen_unseen

    rows = [
        {
            "variant": "v",
            "task": "wipe_table",
            "variation": "seen",
            "success": k == 0,
            "stages": {},
            "metrics": {"erased_fraction": f},
        }
        for k, f in enumerate((0.9, 0.3))
    ]
    table = table_seen_unseen(rows)
    assert table[0] == ["Method", "Wipe Seen", "Wipe Seen Erased", "Wipe Unseen", "Wipe Unseen Erased"]
    assert table[1] == ["v", "50", "60", "-", "-"]


def test_a_policy_carries_its_datasets_palm_wrench_solve_into_its_rollouts(dataset, tmp_path):
    """The wrenches in the proprioception mean what the data's controller solved: the policy
    config takes the dataset's solve, a rollout plays it under that solve, and a dataset of
    another solve is refused for finetuning."""
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy
    from hmc_app.policy.rollout import rollout_operator
    from hmc_app.policy.train import policy_config_for
    from hmc_app.sim.simulation import Simulation

    ds = load_dataset(dataset)
    assert policy_config_for(ds, model_config("tiny")).palm_wrench_solve == "arm"
    joint = HMCPolicy(policy_config_for(ds, model_config("tiny")).replace(palm_wrench_solve="joint"))
    operator = rollout_operator(joint, Simulation("lift_bottle"))
    assert operator.session.controller.config.palm_wrench_solve == "joint"
    save_checkpoint(tmp_path / "joint", joint)
    with pytest.raises(ConfigError, match="palm wrenches of the 'joint' solve"):
        train(_cfg(dataset, tmp_path / "ft", stage="finetune", init=str(tmp_path / "joint"), steps=1), None)


def test_a_policy_carries_its_datasets_observer_gain_into_its_rollouts(dataset, tmp_path):
    """The same for the observer's gain: the policy config takes the dataset's, a rollout
    runs the controller's observer at it, a checkpoint without one (made before the key)
    reads as 40 1/s, and a dataset of another gain is refused for finetuning."""
    from hmc_app.control.force_estimator import OBSERVER_GAIN
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.config import HMCPolicyConfig
    from hmc_app.policy.hmc_policy import HMCPolicy
    from hmc_app.policy.rollout import rollout_operator
    from hmc_app.policy.train import policy_config_for
    from hmc_app.sim.simulation import Simulation

    ds = load_dataset(dataset)
    config = policy_config_for(ds, model_config("tiny"))
    assert config.observer_gain == OBSERVER_GAIN
    legacy = {k: v for k, v in json.loads(config.to_json()).items() if k != "observer_gain"}
    assert HMCPolicyConfig.from_json(json.dumps(legacy)).observer_gain == 40.0
    slow = HMCPolicy(config.replace(observer_gain=40.0))
    operator = rollout_operator(slow, Simulation("lift_bottle"))
    assert operator.session.controller.config.observer_gain == 40.0
    assert operator.session.controller.observer.gain == 40.0
    save_checkpoint(tmp_path / "slow", slow)
    with pytest.raises(ConfigError, match="solve at 40 1/s, the dataset holds ones of"):
        train(_cfg(dataset, tmp_path / "ft", stage="finetune", init=str(tmp_path / "slow"), steps=1), None)
