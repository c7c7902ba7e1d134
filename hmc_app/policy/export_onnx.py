"""`hmc export onnx`: a policy's inference step as an ONNX model, for deployment without
PyTorch.

The exported graph is `HMCPolicy.predict_chunk` for one observation, normalisation
included:

    inputs   image    (1, S, S, 3) uint8   head camera resized to the policy's S x S, RGB
             proprio  (1, P) float32       `PROPRIO_LAYOUT` (+ the episode time [s] last,
                                           for a policy with the time input)
    outputs  action          (1, K, A) float32   the router-blended unified action
             expert_actions  (1, E, K, A)        each expert head's action (its fields only)
             weights         (1, K, E)           the router's weights (the checkpoint's routing)
             wbc             (1, K, W)           the whole-body command

all de-normalised, in the units of `hmc_app.dataset.action_layout.ACTION_LAYOUT`. Beside
the model, a JSON file describes every input and output entry (names, sizes, units), the
chunk, the policy rate, the routing, the palm-wrench solve the proprioception must come
from and the SHA-256 of the weights. Both files are written whole or not at all.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import warnings
from pathlib import Path

import torch

from hmc_app.errors import ConfigError
from hmc_app.policy.checkpoint import load_policy
from hmc_app.policy.hmc_policy import HMCPolicy

__all__ = ["export_onnx", "export_policy", "describe", "OUTPUTS", "INPUTS", "POLICY_RATE"]

INPUTS = ("image", "proprio")
OUTPUTS = ("action", "expert_actions", "weights", "wbc")
#: Observations per second a policy of this package is trained and played at [Hz].
POLICY_RATE = 25.0
_WBC_NAMES = ("vx", "vy", "yaw_rate", "base_height", "waist_roll", "waist_pitch", "waist_yaw")


class _InferenceStep(torch.nn.Module):
    def __init__(self, policy: HMCPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, image: torch.Tensor, proprio: torch.Tensor):
        out = self.policy.predict_chunk(image, proprio)
        return tuple(out[name] for name in OUTPUTS)


def describe(policy: HMCPolicy, weights_sha256: str = "") -> dict:
    """The JSON description of an exported policy's inputs and outputs."""
    from hmc_app.dataset.action_layout import ACTION_LAYOUT
    from hmc_app.dataset.dataset import PROPRIO_LAYOUT

    c = policy.config
    proprio = [{"name": n, "size": s, "unit": u, "source": src} for n, s, u, src in PROPRIO_LAYOUT]
    if c.time_input:
        proprio.append({"name": "episode_time", "size": 1, "unit": "s", "source": "time since the policy started"})
    s = c.image_size
    return {
        "format": "hmc-policy-onnx",
        "inputs": {
            "image": {"shape": [1, s, s, 3], "dtype": "uint8", "meaning": "head camera, RGB, resized to S x S"},
            "proprio": {"shape": [1, c.proprio_dim], "dtype": "float32", "fields": proprio},
        },
        "outputs": {
            "action": {"shape": [1, c.chunk, c.action_dim], "dtype": "float32", "fields": ACTION_LAYOUT.to_json()},
            "expert_actions": {"shape": [1, c.n_experts, c.chunk, c.action_dim], "dtype": "float32"},
            "weights": {"shape": [1, c.chunk, c.n_experts], "dtype": "float32", "experts": list(c.experts)},
            "wbc": {"shape": [1, c.chunk, c.wbc_dim], "dtype": "float32", "names": list(_WBC_NAMES[: c.wbc_dim])},
        },
        "chunk": c.chunk,
        "policy_rate_hz": POLICY_RATE,
        "routing": c.router,
        "single_head": c.single_head,
        "palm_wrench_solve": c.palm_wrench_solve,
        "observer_gain": c.observer_gain,
        "weights_sha256": weights_sha256,
    }


def _write_atomically(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _check_exporter() -> None:
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ModuleNotFoundError:
        raise ConfigError("hmc export onnx needs onnx and onnxscript: pip install 'hmc_app[export]'") from None


def export_policy(policy: HMCPolicy, out: str | Path, *, weights_sha256: str = "") -> tuple[Path, Path]:
    """Export `policy`'s inference step to the ONNX file `out` and its description to `out`
    with the suffix .json (see the module docstring); returns both paths."""
    _check_exporter()
    out = Path(out)
    if out.suffix != ".onnx":
        raise ConfigError(f"--out must name a .onnx file, got {out}")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {out}: no folder {out.parent}")
    policy = policy.eval()
    c = policy.config
    image = torch.zeros((1, c.image_size, c.image_size, 3), dtype=torch.uint8)
    proprio = torch.zeros((1, c.proprio_dim), dtype=torch.float32)
    step = _InferenceStep(policy).eval()
    quiet = logging.getLogger("torch.onnx")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # it notes the torchvision operators it could not register
    try:
        # The exporter narrates its passes on stdout and warns about torch internals.
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                step, (image, proprio), input_names=list(INPUTS), output_names=list(OUTPUTS), dynamo=True
            )
    finally:
        quiet.setLevel(level)
    if program is None:
        raise ConfigError("the ONNX exporter returned no model")
    staged = out.with_name(out.name + ".export")
    try:
        program.save(str(staged))
        os.replace(staged, out)
    finally:
        staged.unlink(missing_ok=True)
    description = out.with_suffix(".json")
    _write_atomically(description, json.dumps(describe(policy, weights_sha256), indent=1).encode())
    return out, description


def export_onnx(checkpoint: str | Path, out: str | Path, *, router: str | None = None) -> tuple[Path, Path]:
    """Export a checkpoint (see `export_policy`); router: a routing of
    `hmc_app.policy.config.ROUTER_MODES` to bake in (default: the checkpoint's)."""
    from hmc_app.policy.evaluate import weights_fingerprint

    _check_exporter()
    policy = load_policy(checkpoint, router=router)
    return export_policy(policy, out, weights_sha256=weights_fingerprint(checkpoint))
