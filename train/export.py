"""Export a trained policy as plain NumPy weights with a NumPy inference function.

    python -m train.export runs/cartpole_swingup-ppo-<stamp> [--out policy.npz] [--checkpoint best]

The ``.npz`` holds the observation normaliser (``obs_mean``, ``obs_std``),
the MLP's kernels and biases (``W0, b0, W1, b1, ...``) and, as strings,
the activation and the output rule (and ``action_repeat``: hold each action
that many control steps, as the run was trained), so that :func:`numpy_policy` (twenty
lines of NumPy, no JAX) reproduces the deterministic action of the JAX
policy (tested to 1e-5). Brax's PPO and SAC policies are MLPs whose output
is ``(loc, scale)`` of a tanh-squashed Gaussian; the deterministic action is
``tanh(loc)``. PPO uses swish activations, SAC relu (Brax's defaults, which
``train.policies`` keeps). Other algorithms export when their ``train.<algo>``
module provides ``export_numpy(cfg, params) -> dict`` with the same keys.

ONNX (``--onnx``, needs the ``onnx`` extra): the converters that would apply
(``jax2onnx``, ``tf2onnx`` via ``jax2tf``) pull in TensorFlow or are young, so
the graph is not converted from JAX but written from the exported arrays with
the ``onnx`` package's own helpers (normalise, Gemm + activation per layer,
the output rule): :func:`to_onnx`. Tested with ``onnxruntime`` against
:func:`numpy_policy` and the JAX policy (1e-5).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from toolkit.io import write_atomic
from train import policies, run_folder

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


def brax_export(algo: str, cfg, params) -> dict[str, Any]:
  """Arrays of a Brax PPO/SAC policy: params = (normaliser, policy, ...)."""
  norm, pol = params[0], params[1]
  layers = _dense_layers(pol)
  act_size = layers[-1][1].shape[0] // 2
  out = {
    "activation": "swish" if algo == "ppo" else "relu",
    "output": "tanh_loc",
    "action_size": act_size,
    # control steps each action is held for (1: act at every step); the
    # exported function is one decision, the caller holds it that long
    "action_repeat": int(getattr(cfg, "action_repeat", 1)),
  }
  if getattr(cfg, "normalize_observations", True):
    out["obs_mean"] = np.asarray(norm.mean, np.float64)
    out["obs_std"] = np.asarray(norm.std, np.float64)
  else:
    out["obs_mean"] = np.zeros(layers[0][0].shape[0])
    out["obs_std"] = np.ones(layers[0][0].shape[0])
  for i, (w, b) in enumerate(layers):
    out[f"W{i}"], out[f"b{i}"] = w, b
  return out


def export_params(algo: str, cfg, params) -> dict[str, Any]:
  if algo in ("ppo", "sac"):
    return brax_export(algo, cfg, params)

  mod = policies.algo_module(algo)
  if not hasattr(mod, "export_numpy"):
    raise ValueError(f"algo={algo!r}: train.{algo} has no export_numpy(cfg, params); cannot export")
  return mod.export_numpy(cfg, params)


def _write_atomic(path: str, suffix: str, write) -> str:
  """``write(binary file)`` into a temp file beside ``path``, then rename: never a half file."""

  return write_atomic(path, suffix, write)


def save(path: str, arrays: dict[str, Any]) -> str:
  """Write the ``.npz`` atomically."""
  return _write_atomic(path, ".npz", lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def load(path: str) -> dict[str, Any]:
  with np.load(path, allow_pickle=False) as z:
    return {k: (str(z[k]) if z[k].dtype.kind == "U" else z[k]) for k in z.files}


def numpy_policy(exported: dict[str, Any]):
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


def to_onnx(exported: dict[str, Any]):
  """An ONNX model (input ``obs`` (N, obs_size) float32, output ``action``) computing
  :func:`numpy_policy` of ``exported``, built with ``onnx.helper``."""
  import onnx
  from onnx import TensorProto, helper, numpy_helper

  n = sum(1 for k in exported if k.startswith("W"))
  act, rule, k = str(exported["activation"]), str(exported["output"]), int(exported["action_size"])
  if act not in ACTIVATIONS:
    raise ValueError(f"activation={act!r}: expected one of {', '.join(ACTIVATIONS)}")
  f32 = lambda a: np.asarray(a, np.float32)
  inits = [
    numpy_helper.from_array(f32(exported["obs_mean"]), "obs_mean"),
    numpy_helper.from_array(f32(exported["obs_std"]), "obs_std"),
  ]
  nodes = [helper.make_node("Sub", ["obs", "obs_mean"], ["c"]), helper.make_node("Div", ["c", "obs_std"], ["h0"])]
  h = "h0"
  for i in range(n):
    inits += [
      numpy_helper.from_array(f32(exported[f"W{i}"]), f"W{i}"),
      numpy_helper.from_array(f32(exported[f"b{i}"]), f"b{i}"),
    ]
    nodes.append(helper.make_node("Gemm", [h, f"W{i}", f"b{i}"], [f"z{i}"]))
    h = f"z{i}"
    if i < n - 1 and act != "identity":
      if act == "swish":
        nodes += [helper.make_node("Sigmoid", [h], [f"sig{i}"]), helper.make_node("Mul", [h, f"sig{i}"], [f"a{i}"])]
      else:
        nodes.append(helper.make_node({"relu": "Relu", "tanh": "Tanh"}[act], [h], [f"a{i}"]))
      h = f"a{i}"
  if rule == "tanh_loc":
    inits += [
      numpy_helper.from_array(np.array([0], np.int64), "s0"),
      numpy_helper.from_array(np.array([k], np.int64), "s1"),
      numpy_helper.from_array(np.array([1], np.int64), "ax"),
    ]
    nodes += [helper.make_node("Slice", [h, "s0", "s1", "ax"], ["loc"]), helper.make_node("Tanh", ["loc"], ["action"])]
  elif rule == "tanh":
    nodes.append(helper.make_node("Tanh", [h], ["action"]))
  elif rule == "argmax_bins":
    inits += [
      numpy_helper.from_array(f32(exported["bins"]), "bins"),
      numpy_helper.from_array(np.array([1], np.int64), "ax"),
    ]
    nodes += [
      helper.make_node("ArgMax", [h], ["i"], axis=1, keepdims=0),
      helper.make_node("Gather", ["bins", "i"], ["g"]),
      helper.make_node("Unsqueeze", ["g", "ax"], ["action"]),
    ]
  else:
    raise ValueError(f"output={rule!r}: unknown output rule")
  obs_size = int(np.asarray(exported["obs_mean"]).shape[0])
  graph = helper.make_graph(
    nodes,
    "policy",
    [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["N", obs_size])],
    [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["N", None])],
    inits,
  )
  model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="train.export")
  model.ir_version = min(model.ir_version, 9)  # readable by older runtimes too
  onnx.checker.check_model(model)
  return model


def save_onnx(path: str, exported: dict[str, Any]) -> str:
  """Write :func:`to_onnx` of ``exported`` atomically."""
  data = to_onnx(exported).SerializeToString()
  return _write_atomic(path, ".onnx", lambda f: f.write(data))


def export_run(run_dir: str, out: str | None = None, checkpoint: str = "best", onnx_out: str | None = None) -> str:

  algo, cfg, env_name, _, params, step = run_folder.load_run(run_dir, checkpoint)
  arrays = export_params(algo, cfg, params)
  if onnx_out:
    save_onnx(onnx_out, arrays)
  arrays.update(env=env_name, algo=algo, checkpoint_step=step)
  return save(out or os.path.join(run_dir, "policy.npz"), arrays)


def main(argv: Sequence[str] | None = None) -> int:
  p = argparse.ArgumentParser(prog="python -m train.export", description=__doc__.split("\n\n")[0])
  p.add_argument("run_dir")
  p.add_argument("--out", default=None, help="output .npz [default: RUN_DIR/policy.npz]")
  p.add_argument("--checkpoint", default="best", help="'best', 'last' or a step")
  p.add_argument(
    "--onnx",
    nargs="?",
    const="",
    default=None,
    metavar="PATH",
    help="also write an ONNX model [default PATH: beside the .npz, policy.onnx]; "
    "needs `pip install onnx` (the 'onnx' extra)",
  )
  a = p.parse_args(argv)
  onnx_out = None
  if a.onnx is not None:
    onnx_out = a.onnx or os.path.splitext(a.out or os.path.join(a.run_dir, "policy.npz"))[0] + ".onnx"
    try:
      import onnx  # noqa: F401
    except ImportError:
      print("python -m train.export: error: --onnx needs the onnx package: pip install -e '.[onnx]'", file=sys.stderr)
      return 2
  try:
    path = export_run(a.run_dir, a.out, a.checkpoint, onnx_out)
  except (ValueError, FileNotFoundError) as e:
    print(f"python -m train.export: error: {e}", file=sys.stderr)
    return 2
  print(f"wrote {path}" + (f" and {onnx_out}" if onnx_out else ""))
  return 0


if __name__ == "__main__":
  sys.exit(main())
