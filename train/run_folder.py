"""A run folder's checkpoints and saved config: which checkpoint to score, and the run reloaded.

Below :mod:`train.evaluate` and :mod:`train.export`, which both read run folders.
"""

from __future__ import annotations

import json
import math
import os

from toolkit import io as run_io
from train import policies, run_config


def pick_checkpoint(run_dir: str, which="best"):
  """(step, path) of a run's checkpoint: 'last', 'best' (highest periodic eval
  reward in metrics.jsonl among the checkpoints present, skipping evaluations
  with NaN-ended episodes) or a step number."""
  ckpts = dict(run_io.list_checkpoints(run_dir))
  if not ckpts:
    raise FileNotFoundError(f"{run_dir}: no complete checkpoint under {run_io.CKPT_DIR}/")
  if which == "last":
    step = max(ckpts)
  elif which == "best":
    # An evaluation in which any episode ended on a NaN state is never "best":
    # such an episode ends at once with reward 0, which beats every real
    # policy on an all-negative reward (seen with DDPG on the double swing-up).
    rows = [
      r
      for r in run_io.read_jsonl(os.path.join(run_dir, "metrics.jsonl"))
      if r.get("step") in ckpts
      and r.get("eval_reward") is not None
      and math.isfinite(r["eval_reward"])
      and not (r.get("eval/episode_end/nan") or 0) > 0
    ]
    # ties go to the later checkpoint
    step = max(rows, key=lambda r: (r["eval_reward"], r["step"]))["step"] if rows else max(ckpts)
  else:
    step = int(which)
    if step not in ckpts:
      raise ValueError(f"checkpoint={which!r}: no such step; have {sorted(ckpts)}")
  return step, ckpts[step]


def load_run(run_dir: str, which="last"):
  """(algo, algo config, env name, env overrides, params, step) of a run folder."""
  path = os.path.join(run_dir, "config.json")
  if not os.path.exists(path):
    raise FileNotFoundError(f"{run_dir}: no config.json; expected a run folder written by a train.<algo> entry point")
  with open(path) as f:
    saved = json.load(f)
  algo = saved.get("algo")
  mod = policies.algo_module(algo, where=path)
  cfg = run_config.from_saved(mod.CONFIG_CLS, saved["config"])
  step, ck_path = pick_checkpoint(run_dir, which)
  params = policies.restore_for(algo, run_io.load_checkpoint(ck_path))
  return algo, cfg, saved["env"], saved["env_overrides"], params, step
