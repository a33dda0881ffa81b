"""Export a trained policy as plain NumPy weights with a NumPy inference function.

    python -m train.export runs/cartpole_swingup-ppo-<stamp> [--out policy.npz] [--checkpoint best]

The ``.npz`` holds the observation normaliser (``obs_mean``, ``obs_std``),
the MLP's kernels and biases (``W0, b0, W1, b1, ...``) and, as strings,
the activation and the output rule, so that :func:`numpy_policy` (twenty
lines of NumPy, no JAX) reproduces the deterministic action of the JAX
policy (tested to 1e-5). Brax's PPO and SAC policies are MLPs whose output
is ``(loc, scale)`` of a tanh-squashed Gaussian; the deterministic action is
``tanh(loc)``. PPO uses swish activations, SAC relu (Brax's defaults, which
``train.policies`` keeps). Other algorithms export when their ``train.<algo>``
module provides ``export_numpy(cfg, params) -> dict`` with the same keys.

ONNX: not written. The converters that would apply here (``jax2onnx``,
``tf2onnx`` via ``jax2tf``) pull in TensorFlow or are young; a NumPy MLP is
portable to any runtime (C, microcontrollers, ONNX by hand) and is what this
module guarantees.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Any, Dict, Optional, Sequence

import numpy as np

ACTIVATIONS = {
    "swish": lambda x: x / (1.0 + np.exp(-x)),
    "relu": lambda x: np.maximum(x, 0.0),
    "tanh": np.tanh,
    "identity": lambda x: x,
}


def _dense_layers(policy_params: Any):
  p = policy_params["params"] if "params" in policy_params else policy_params
  names = sorted(p, key=lambda k: int(k.split("_")[-1]))
  return [(np.asarray(p[n]["kernel"], np.float64), np.asarray(p[n]["bias"], np.float64)) for n in names]


def brax_export(algo: str, cfg, params) -> Dict[str, Any]:
  """Arrays of a Brax PPO/SAC policy: params = (normaliser, policy, ...)."""
  norm, pol = params[0], params[1]
  layers = _dense_layers(pol)
  act_size = layers[-1][1].shape[0] // 2
  out = {"activation": "swish" if algo == "ppo" else "relu", "output": "tanh_loc",
         "action_size": act_size}
  if getattr(cfg, "normalize_observations", True):
    out["obs_mean"] = np.asarray(norm.mean, np.float64)
    out["obs_std"] = np.asarray(norm.std, np.float64)
  else:
    out["obs_mean"] = np.zeros(layers[0][0].shape[0])
    out["obs_std"] = np.ones(layers[0][0].shape[0])
  for i, (w, b) in enumerate(layers):
    out[f"W{i}"], out[f"b{i}"] = w, b
  return out


def export_params(algo: str, cfg, params) -> Dict[str, Any]:
  if algo in ("ppo", "sac"):
    return brax_export(algo, cfg, params)
  from train import policies  # pylint: disable=g-import-not-at-top
  mod = policies.algo_module(algo)
  if not hasattr(mod, "export_numpy"):
    raise ValueError(f"algo={algo!r}: train.{algo} has no export_numpy(cfg, params); cannot export")
  return mod.export_numpy(cfg, params)


def save(path: str, arrays: Dict[str, Any]) -> str:
  """Write the ``.npz`` atomically."""
  d = os.path.dirname(os.path.abspath(path))
  os.makedirs(d, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=".npz")
  os.close(fd)
  try:
    with open(tmp, "wb") as f:
      np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
    from train.io import default_mode  # pylint: disable=g-import-not-at-top
    os.chmod(tmp, default_mode())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise
  return path


def load(path: str) -> Dict[str, Any]:
  with np.load(path, allow_pickle=False) as z:
    return {k: (str(z[k]) if z[k].dtype.kind == "U" else z[k]) for k in z.files}


def numpy_policy(exported: Dict[str, Any]):
  """``act(obs) -> action`` in NumPy (obs ``(..., obs_size)``), deterministic."""
  act_fn = ACTIVATIONS[str(exported["activation"])]
  n = sum(1 for k in exported if k.startswith("W"))
  ws = [(exported[f"W{i}"], exported[f"b{i}"]) for i in range(n)]
  mean, std = exported["obs_mean"], exported["obs_std"]
  rule = str(exported["output"])
  k = int(exported["action_size"])

  def act(obs):
    h = (np.asarray(obs, np.float64) - mean) / std
    for i, (w, b) in enumerate(ws):
      h = h @ w + b
      if i < n - 1:
        h = act_fn(h)
    if rule == "tanh_loc":
      return np.tanh(h[..., :k])
    if rule == "tanh":
      return np.tanh(h)
    if rule == "argmax_bins":  # discrete-action heads (DQN): bin centres in [-1, 1]
      bins = exported["bins"]
      return bins[np.argmax(h, axis=-1)][..., None]
    raise ValueError(f"output={rule!r}: unknown output rule")
  return act


def export_run(run_dir: str, out: Optional[str] = None, checkpoint: str = "best") -> str:
  from train import evaluate as ev  # pylint: disable=g-import-not-at-top
  algo, cfg, env_name, _, params, step = ev.load_run(run_dir, checkpoint)
  arrays = export_params(algo, cfg, params)
  arrays.update(env=env_name, algo=algo, checkpoint_step=step)
  return save(out or os.path.join(run_dir, "policy.npz"), arrays)


def main(argv: Optional[Sequence[str]] = None) -> int:
  p = argparse.ArgumentParser(prog="python -m train.export", description=__doc__.split("\n\n")[0])
  p.add_argument("run_dir")
  p.add_argument("--out", default=None, help="output .npz [default: RUN_DIR/policy.npz]")
  p.add_argument("--checkpoint", default="best", help="'best', 'last' or a step")
  a = p.parse_args(argv)
  try:
    path = export_run(a.run_dir, a.out, a.checkpoint)
  except (ValueError, FileNotFoundError) as e:
    print(f"python -m train.export: error: {e}", file=sys.stderr)
    return 2
  print(f"wrote {path}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
