"""`hmc bench policy`: inference latency (p50/p95, one observation) in torch and, with the
export packages installed, of the same step exported to ONNX and run by ONNX Runtime, and
training samples per second, on the CPU, for the policy sizes, with the dataset's real
layout sizes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hmc_app.dataset.action_layout import ACTION_LAYOUT
from hmc_app.dataset.dataset import PROPRIO_LAYOUT
from hmc_app.errors import ConfigError
from hmc_app.policy.config import model_config
from hmc_app.vocabulary import EXPERTS

__all__ = ["bench_policy", "format_policy_bench", "broken_checkpoint"]


def _config(size: str, image_size: int, chunk: int, time_token: int = 0):

    masks = tuple(tuple(int(x) for x in ACTION_LAYOUT.head_mask(e)) for e in EXPERTS)
    proprio = sum(s for _, s, _, _ in PROPRIO_LAYOUT) + (1 if time_token else 0)  # the time entry
    return model_config(size).replace(
        action_dim=ACTION_LAYOUT.size,
        expert_masks=masks,
        proprio_dim=proprio,
        chunk=chunk,
        image_size=image_size,
        time_input=bool(time_token),
        time_token=int(time_token),
    )


def _onnx_latency(model, image, proprio, calls: int) -> np.ndarray | None:
    """Per-call times [ms] of the same inference step exported to ONNX and run by
    onnxruntime on one thread (None when the export packages are not installed)."""
    import tempfile

    try:
        import onnxruntime as ort

        from hmc_app.policy.export_onnx import export_policy

        with tempfile.TemporaryDirectory() as tmp:
            path, _ = export_policy(model, Path(tmp) / "policy.onnx")
            options = ort.SessionOptions()
            options.intra_op_num_threads = 1
            session = ort.InferenceSession(str(path), options)
    except (ModuleNotFoundError, ConfigError):
        return None
    feed = {"image": image.numpy(), "proprio": proprio.numpy()}
    return _call_times_ms(lambda: session.run(None, feed), calls)


def _call_times_ms(call, calls: int, warmup: int = 10) -> np.ndarray:
    """Wall time [ms] of each of `calls` calls of `call`, after `warmup` untimed ones."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return np.array(times) * 1e3


def bench_policy(
    *,
    size: str = "cpu",
    image_size: int = 96,
    chunk: int = 16,
    calls: int = 200,
    batch_size: int = 32,
    train_steps: int = 20,
    threads: int = 0,
    time_token: int = 0,
) -> dict:
    """time_token: time input with a Fourier time token of that many frequencies (0: none).
    torch loads here, so reading this signature (the command line's defaults) does not."""
    import torch

    from hmc_app.policy.hmc_policy import HMCPolicy

    if threads:
        torch.set_num_threads(threads)
    cfg = _config(size, image_size, chunk, time_token)
    model = HMCPolicy(cfg).eval()
    obs_img = torch.randint(0, 255, (1, image_size, image_size, 3), dtype=torch.uint8)
    obs_prop = torch.randn(1, cfg.proprio_dim)
    ms = _call_times_ms(lambda: model.predict_chunk(obs_img, obs_prop), calls)
    onnx_ms = _onnx_latency(model, obs_img, obs_prop, calls)
    model.train()
    b = batch_size
    batch = {
        "image": torch.randint(0, 255, (b, image_size, image_size, 3), dtype=torch.uint8),
        "proprio": torch.randn(b, cfg.proprio_dim),
        "action": torch.randn(b, chunk, cfg.action_dim),
        "action_mask": torch.ones(b, chunk, cfg.action_dim, dtype=torch.bool),
        "wbc": torch.randn(b, chunk, cfg.wbc_dim),
        "chunk_mask": torch.ones(b, chunk, dtype=torch.bool),
        "router_target": torch.softmax(torch.randn(b, chunk, cfg.n_experts), -1),
    }
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    for _ in range(2):
        loss, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    t0 = time.perf_counter()
    for _ in range(train_steps):
        loss, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    sps = b * train_steps / (time.perf_counter() - t0)
    params = sum(p.numel() for p in model.parameters())
    return {
        "size": size + (f", time token {time_token}" if time_token else ""),
        "params": params,
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "train_samples_per_s": float(sps),
        "onnx_p50_ms": None if onnx_ms is None else float(np.percentile(onnx_ms, 50)),
        "onnx_p95_ms": None if onnx_ms is None else float(np.percentile(onnx_ms, 95)),
        "threads": torch.get_num_threads(),
    }


def format_policy_bench(r: dict) -> str:
    onnx = (
        "- (pip install 'hmc_app[export]')"
        if r.get("onnx_p50_ms") is None
        else f"{r['onnx_p50_ms']:.2f} / {r['onnx_p95_ms']:.2f}"
    )
    return "\n".join(
        [
            "| policy size | parameters | inference p50 / p95 (ms), torch | the same, ONNX Runtime (1 thread) "
            "| training samples/s | threads |",
            "|---|---|---|---|---|---|",
            f"| {r['size']} | {r['params'] / 1e6:.2f} M | {r['p50_ms']:.2f} / {r['p95_ms']:.2f} | {onnx} | "
            f"{r['train_samples_per_s']:.0f} | {r['threads']} |",
        ]
    )


def broken_checkpoint(path, how: str) -> str:
    """A tiny checkpoint at `path` whose every output is NaN ("nan": NaN weights) or
    overflows ("huge": random weights x 1e6), for fault injection (`hmc bench faults`)."""
    import torch

    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy

    if how not in ("nan", "huge"):
        raise ConfigError(f"broken_checkpoint: how must be nan or huge, got {how!r}")
    torch.manual_seed(0)
    model = HMCPolicy(_config("tiny", 32, 4))
    with torch.no_grad():
        for p in model.parameters():
            if how == "nan":
                p.fill_(float("nan"))
            else:
                p.mul_(1e6)
    return str(save_checkpoint(path, model, meta={"stage": "test", "step": 0}))
