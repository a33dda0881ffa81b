"""train.export's ONNX graph equals its NumPy inference for every activation and output rule."""

import itertools

import numpy as np
import onnxruntime as ort
import pytest

from train import export


def _mlp(act, rule, seed=0, sizes=(5, 16, 8, 4)):
  rng = np.random.default_rng(seed)
  out = {
    "activation": act,
    "output": rule,
    "action_size": 2,
    "obs_mean": rng.normal(size=sizes[0]),
    "obs_std": rng.uniform(0.5, 2.0, sizes[0]),
  }
  for i, (a, b) in enumerate(itertools.pairwise(sizes)):
    out[f"W{i}"], out[f"b{i}"] = rng.normal(size=(a, b)) / np.sqrt(a), rng.normal(size=b) * 0.1
  if rule == "argmax_bins":
    out["bins"] = np.linspace(-1.0, 1.0, sizes[-1])
  return out


@pytest.mark.parametrize(
  "act,rule",
  [("swish", "tanh_loc"), ("relu", "tanh_loc"), ("tanh", "tanh"), ("identity", "tanh"), ("relu", "argmax_bins")],
)
def test_onnx_equals_numpy_policy(tmp_path, act, rule):
  exp = _mlp(act, rule)
  obs = np.random.default_rng(1).normal(size=(64, 5)) * 2.0
  want = export.numpy_policy(exp)(obs)
  path = export.save_onnx(str(tmp_path / "p.onnx"), exp)
  got = ort.InferenceSession(path, providers=["CPUExecutionProvider"]).run(["action"], {"obs": obs.astype(np.float32)})[
    0
  ]
  assert got.shape == want.shape
  np.testing.assert_allclose(got, want, atol=1e-5)
  assert len(set(np.round(want.ravel(), 6))) > 1  # not a constant policy


def test_onnx_rejects_unknown_rules_and_writes_nothing(tmp_path):
  with pytest.raises(ValueError, match="output"):
    export.save_onnx(str(tmp_path / "p.onnx"), _mlp("relu", "softmax"))
  with pytest.raises(ValueError, match="activation"):
    export.save_onnx(str(tmp_path / "p.onnx"), _mlp("gelu", "tanh"))
  assert list(tmp_path.iterdir()) == []
