"""`hmc export onnx`: the exported inference step, run by ONNX Runtime on observations
from a recorded episode, gives the torch policy's outputs to 1e-4; its description names
every input and output; bad arguments are one-line errors that write nothing."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from hmc_app.cli import main

MODEL = Path(__file__).resolve().parents[1] / "models" / "hmc_lift_bottle"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Observations of a recorded scripted episode, as a dataset holds them."""
    from hmc_app.dataset.build import build_dataset
    from hmc_app.dataset.dataset import load_dataset
    from hmc_app.demos.demos import run_episode

    folder = tmp_path_factory.mktemp("onnx")
    r = run_episode("lift_bottle", "multi", "seen", 3, out=folder / "rec", max_time=1.5, camera_every=20)
    assert r.path is not None
    ds = load_dataset(build_dataset([r.path], folder / "ds"))
    return folder, ds


def test_the_onnx_policy_matches_the_torch_policy_on_recorded_observations(recorded):
    import onnxruntime as ort

    from hmc_app.policy.checkpoint import load_policy
    from hmc_app.policy.export_onnx import OUTPUTS

    folder, ds = recorded
    out = folder / "bottle.onnx"
    assert main(["export", "onnx", str(MODEL), "--out", str(out)]) == 0
    policy = load_policy(MODEL).eval()
    session = ort.InferenceSession(str(out))
    picks = np.linspace(0, len(ds) - 1, 8).round().astype(int)
    images, proprios = np.asarray(ds.arrays["image"]), np.asarray(ds.arrays["proprio"])
    assert proprios.shape[1] == policy.config.proprio_dim
    for i in picks:
        image, proprio = np.array(images[i][None]), proprios[i][None].astype(np.float32)  # writable copies
        ran = session.run(list(OUTPUTS), {"image": image, "proprio": proprio})
        got = {name: np.asarray(value) for name, value in zip(OUTPUTS, ran)}
        want = policy.predict_chunk(torch.from_numpy(image), torch.from_numpy(proprio))
        for name in OUTPUTS:
            np.testing.assert_allclose(got[name], want[name].numpy(), atol=1e-4, rtol=1e-4, err_msg=name)
    info = json.loads(out.with_suffix(".json").read_text())
    c = policy.config
    assert info["outputs"]["action"]["shape"] == [1, c.chunk, c.action_dim]
    fields = info["outputs"]["action"]["fields"]
    assert sum(int(np.prod(f["shape"])) for f in fields) == c.action_dim and {"q_d", "hybrid.force"} <= {
        f["name"] for f in fields
    }
    assert sum(f["size"] for f in info["inputs"]["proprio"]["fields"]) == c.proprio_dim
    assert info["outputs"]["weights"]["experts"] == list(c.experts) and info["routing"] == c.router


def test_bad_export_arguments_are_one_line_errors_and_write_nothing(tmp_path, capsys):
    assert main(["export", "onnx", str(tmp_path), "--out", str(tmp_path / "x.onnx")]) == 2
    assert "not a checkpoint directory" in capsys.readouterr().err
    assert main(["export", "onnx", str(MODEL), "--out", str(tmp_path / "x.pt")]) == 2
    assert "must name a .onnx file" in capsys.readouterr().err
    assert main(["export", "onnx", str(MODEL), "--out", str(tmp_path / "no" / "x.onnx")]) == 2
    assert "no folder" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
