"""HMC-Policy model on tiny configurations (CPU): it can learn, its router is a
distribution, the losses do what the paper says."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from hmc_app.errors import ConfigError
from hmc_app.policy import HMCPolicy, HMCPolicyConfig

# One thread: tiny models gain nothing from more, and OpenMP threads that spin against
# other work on a two-core machine make each step a hundred times slower.
torch.set_num_threads(1)

A, K, E, W, P = 10, 4, 4, 7, 12
MASKS = (
    (1,) * 4 + (0,) * 6,  # position: joint targets
    (1,) * 4 + (1, 1) + (0,) * 4,  # joint impedance: joint targets + stiffness
    (0,) * 6 + (1, 1, 1, 0),  # Cartesian: palm targets + stiffness
    (0,) * 6 + (1, 1, 1, 1),  # hybrid: palm targets + force
)


def tiny(**kw) -> HMCPolicyConfig:
    base: dict[str, Any] = dict(
        image_size=32,
        vis_grid=2,
        proprio_dim=P,
        n_prop_tokens=2,
        d_model=32,
        n_layers=1,
        n_heads=2,
        ff_dim=64,
        dropout=0.0,
        chunk=K,
        action_dim=A,
        expert_masks=MASKS,
        wbc_dim=W,
        head_hidden=64,
    )
    base.update(kw)
    return HMCPolicyConfig(**base)


def batch(b: int = 8, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    modality = torch.randint(0, E, (b,), generator=g)
    target = torch.nn.functional.one_hot(modality, E).float()[:, None, :].expand(b, K, E).clone()
    mask = torch.tensor(MASKS, dtype=torch.float32)[modality][:, None, :].expand(b, K, A).clone()
    return {
        "image": torch.randint(0, 255, (b, 32, 32, 3), generator=g, dtype=torch.uint8),
        "proprio": torch.randn(b, P, generator=g),
        "action": torch.randn(b, K, A, generator=g) * mask,
        "action_mask": mask,
        "wbc": torch.randn(b, K, W, generator=g),
        "chunk_mask": torch.ones(b, K),
        "router_target": target,
    }


def test_the_policy_overfits_a_single_batch():
    torch.manual_seed(0)
    model = HMCPolicy(tiny())
    data = batch()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    first = None
    for _ in range(300):
        loss, info = model(data, stage="finetune")
        first = first if first is not None else info["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert first is not None
    assert info["action_l1"] < 0.1 * 1.0 and info["loss"] < 0.2 * first, info


def test_router_outputs_lie_on_the_simplex():
    model = HMCPolicy(tiny()).eval()
    out = model.predict_chunk(batch()["image"], batch()["proprio"])
    w = out["weights"]
    assert torch.all(w >= 0) and torch.allclose(w.sum(-1), torch.ones(w.shape[:-1]), atol=1e-6)
    hard = HMCPolicy(tiny(router="argmax")).eval()
    hard.load_state_dict(model.state_dict())
    wh = hard.predict_chunk(batch()["image"], batch()["proprio"])["weights"]
    assert set(wh.unique().tolist()) <= {0.0, 1.0} and torch.allclose(wh.sum(-1), torch.ones(wh.shape[:-1]))
    # argmax routing picks the soft router's top expert
    assert torch.equal(wh.argmax(-1), w.argmax(-1))


def test_kl_term_is_zero_when_the_router_matches_its_target():
    model = HMCPolicy(tiny(lambda_router=1.0)).eval()
    data = batch()
    with torch.no_grad():
        out = model.heads(model.encode(data["image"], data["proprio"]))
        data["router_target"] = torch.softmax(out["router_logits"], -1)
        _, info = model(data, stage="finetune")
    assert abs(info["router_kl"]) < 1e-6
    data["router_target"] = torch.nn.functional.one_hot(torch.zeros(8, K, dtype=torch.long), E).float()
    with torch.no_grad():
        _, info = model(data, stage="finetune")
    assert info["router_kl"] > 0.1


def test_each_expert_head_predicts_only_its_fields():
    model = HMCPolicy(tiny()).eval()
    out = model.predict_chunk(batch()["image"], batch()["proprio"])
    acts = out["expert_actions"]  # (B, E, K, A)
    for e, mask in enumerate(MASKS):
        off = torch.tensor(mask) == 0
        assert torch.all(acts[:, e, :, off] == 0)


def test_select_action_plays_a_chunk_then_replans():
    model = HMCPolicy(tiny()).eval()
    obs = {"image": batch()["image"][0], "proprio": batch()["proprio"][0]}
    chunk = model.predict_chunk(obs["image"][None], obs["proprio"][None])
    model.reset()
    steps = [model.select_action(obs, execute=3) for _ in range(3)]
    for k, step in enumerate(steps):
        torch.testing.assert_close(step["action"], chunk["action"][0, k])
    assert not model._queue
    model.reset()


def test_temporal_ensembling_averages_the_chunks_that_cover_a_step():
    """ACT's temporal ensembling: at step 1 the action is exp(-m i)-weighted mean of the
    first chunk's step 1 (i = 0, the oldest) and the second chunk's step 0 (i = 1)."""
    model = HMCPolicy(tiny()).eval()
    b = batch()
    obs = [{"image": b["image"][k], "proprio": b["proprio"][k]} for k in range(2)]
    first = model.predict_chunk(obs[0]["image"][None], obs[0]["proprio"][None])
    second = model.predict_chunk(obs[1]["image"][None], obs[1]["proprio"][None])
    assert not torch.allclose(first["action"][0, 1], second["action"][0, 0])  # the two chunks disagree
    m = 0.5
    model.reset()
    step0 = model.select_action(obs[0], ensemble=m)
    step1 = model.select_action(obs[1], ensemble=m)
    torch.testing.assert_close(step0["action"], first["action"][0, 0])
    w = torch.tensor([1.0, np.exp(-m)])
    w = w / w.sum()
    for key, a, c in (
        ("action", first["action"][0, 1], second["action"][0, 0]),
        ("weights", first["weights"][0, 1], second["weights"][0, 0]),
        ("wbc", first["wbc"][0, 1], second["wbc"][0, 0]),
        ("expert_actions", first["expert_actions"][0, :, 1], second["expert_actions"][0, :, 0]),
    ):
        torch.testing.assert_close(step1[key], w[0] * a + w[1] * c)
    assert float(step1["weights"].sum()) == pytest.approx(1.0, abs=1e-6) and bool((step1["weights"] >= 0).all())
    for _ in range(tiny().chunk + 3):  # chunks older than the chunk length drop out
        model.select_action(obs[0], ensemble=m)
    assert len(model._chunks) == tiny().chunk


@pytest.mark.parametrize(
    "field,value", [("d_model", 31), ("router", "fuzzy"), ("expert_masks", MASKS[:2]), ("chunk", 0)]
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field if field != "d_model" else "divisible"):
        tiny(**{field: value})


def test_config_round_trips_through_json():
    c = tiny()
    assert HMCPolicyConfig.from_json(c.to_json()) == c
    with pytest.raises(ConfigError, match="unknown fields"):
        HMCPolicyConfig.from_json('{"bogus": 1}')
    np.testing.assert_equal(len(c.expert_masks), 4)


def test_save_and_load_round_trip_gives_identical_actions(tmp_path):
    from hmc_app.policy.checkpoint import load_policy, load_train_state, save_checkpoint

    torch.manual_seed(1)
    model = HMCPolicy(tiny()).eval()
    model.set_normalization({"action": (torch.randn(A), torch.rand(A) + 0.5)})
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    loss, _ = model(batch(), stage="finetune")
    loss.backward()
    opt.step()
    save_checkpoint(tmp_path / "ckpt", model, meta={"step": 1}, optimizer=opt)
    loaded = load_policy(tmp_path / "ckpt")
    data = batch(seed=3)
    a = model.predict_chunk(data["image"], data["proprio"])
    b = loaded.predict_chunk(data["image"], data["proprio"])
    for key in a:
        assert torch.equal(a[key], b[key]), key
    opt2 = torch.optim.AdamW(loaded.parameters(), lr=1e-3)
    assert load_train_state(tmp_path / "ckpt", opt2)
    assert opt2.state_dict()["state"][0]["exp_avg"].equal(opt.state_dict()["state"][0]["exp_avg"])
    assert not (tmp_path / "ckpt.tmp").exists()


def test_loading_a_broken_checkpoint_gives_a_clear_error(tmp_path):
    from hmc_app.policy.checkpoint import CheckpointError, load_policy, save_checkpoint

    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_policy(tmp_path / "absent")
    save_checkpoint(tmp_path / "c", HMCPolicy(tiny()))
    (tmp_path / "c" / "model.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match="weights do not fit"):
        load_policy(tmp_path / "c")


def _fit_a_raster_in_time(time_token: int, steps: int = 150) -> float:
    """Train on samples that differ only in the episode time t (the last proprioception
    entry), with a wipe-like script as the target: x steps every 4 s, y sweeps back and
    forth in each 4 s; returns the final L1 of the position head (normalised units)."""
    torch.manual_seed(0)
    model = HMCPolicy(tiny(time_input=True, time_token=time_token))
    t = torch.linspace(0.0, 24.0, 96)
    model.proprio_mean[-1], model.proprio_std[-1] = float(t.mean()), float(t.std())
    steps_t = t[:, None] + torch.arange(K) * 0.04  # the chunk's steps, 25 Hz
    line = torch.floor(steps_t / 4.0)
    phase = (steps_t % 4.0) / 4.0
    sweep = torch.where(line % 2 == 0, phase, 1.0 - phase) * 2.0 - 1.0
    action = torch.zeros(len(t), K, A)
    action[..., 0], action[..., 1] = (line - 2.5) / 1.7, sweep
    proprio = torch.zeros(len(t), P)
    proprio[:, -1] = t
    data = {
        "image": torch.zeros(len(t), 32, 32, 3, dtype=torch.uint8),
        "proprio": proprio,
        "action": action,
        "action_mask": torch.zeros(len(t), K, A).index_fill_(2, torch.tensor([0, 1]), 1.0),
        "wbc": torch.zeros(len(t), K, W),
        "chunk_mask": torch.ones(len(t), K),
    }
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(steps):
        loss, info = model(data, stage="pretrain")
        opt.zero_grad()
        loss.backward()
        opt.step()
    return info["position_l1"]


def test_the_time_token_resolves_a_script_that_only_the_clock_tells_apart():
    """A raster whose targets depend on the time alone (the wipe's: the hand passes the same
    places at different moments): with the Fourier time token the policy fits it several
    times better than with the time as one normalised proprioception entry."""
    plain, token = _fit_a_raster_in_time(0), _fit_a_raster_in_time(8)
    assert token < 0.1 and token < 0.3 * plain, (token, plain)


def test_the_time_token_needs_the_time_input():
    with pytest.raises(ConfigError, match="time_token needs time_input"):
        tiny(time_token=8)
    with pytest.raises(ConfigError, match="time_token must be"):
        tiny(time_input=True, time_token=-1)
