"""Is the swing-up under 1 or 2 control steps of action latency feasible with ±300 N on a ±1 m rail?

``python bench/latency_feasibility.py RUN_DIR [--episodes 200] [--seed 0]``

A constructive oracle (a Smith predictor): with a known latency ``L`` and the plant's model, the
action decided now is applied ``L`` steps later, from a state that the decisions already queued
determine. So a controller that simulates those ``L`` queued actions forward from the current
state (native MuJoCo, the env's MJCF) and asks the run's own latency-free policy for the action
at the predicted state plays, under latency ``L``, what the policy plays without latency from the
start advanced by ``L`` steps. Its success rate on the perturbation table's latency rows (the same
starts, ``train.perturb``) is therefore a lower bound on what any controller can reach there; set
beside the policy's own row it says whether a shortfall is physics or learning.

``RUN_DIR``: a run of a task whose observation holds the full state (``cartpole_swingup``:
x, ẋ, θ, θ̇ and sin/cos θ) and no queued actions or past readings, such as the main job's.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import mujoco
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import export
from train import perturb as perturb_lib


def predictor(env, act, latency: int):
  """``act_L(obs (B, obs)) -> (B, 1)``: ``act`` at the state ``latency`` steps ahead under the
  decisions still queued (this controller's own last ``latency`` decisions, 0 before the first)."""
  m = env.mj_model
  lo, hi = env.ctrl_range
  mid, half = (lo + hi) / 2, (hi - lo) / 2
  history: list[np.ndarray] = []
  data: list[mujoco.MjData] = []

  def act_l(obs):
    B = obs.shape[0]
    if not data:
      data.extend(mujoco.MjData(m) for _ in range(B))
    queued = ([np.zeros((B, 1))] * latency + history)[-latency:]  # oldest first
    pred = np.empty_like(obs)
    for b, d in enumerate(data):
      x, xd, th, thd = obs[b, :4]
      d.qpos[:], d.qvel[:] = (x, th), (xd, thd)
      d.time = 0.0
      for a in queued:
        d.ctrl[:] = mid + half * a[b]
        for _ in range(env.config.n_substeps):
          mujoco.mj_step(m, d)
      pred[b] = env.observation(d.qpos.copy(), d.qvel.copy())
    a = np.clip(act(pred), -1.0, 1.0)
    history.append(a)
    return a

  return act_l


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("run_dir")
  p.add_argument("--episodes", type=int, default=200)
  p.add_argument("--seed", type=int, default=0)
  a = p.parse_args(argv)
  algo, _, env_name, over, _, _ = ev.load_run(a.run_dir)
  exported, _ = ev.exported_policy(a.run_dir)
  env0 = mjx_envs.make(env_name, **over)
  c0 = env0.config
  if c0.observed_actions or c0.observed_states or c0.obs_noise_std is not None or env0.family != "single":
    p.error(f"{env_name}: expected a single-pole task observing the full state and no queued actions or past readings")
  table_over = {**over, **perturb_lib.table_overrides(env0.config)}
  env = mjx_envs.make(env_name, **table_over)
  secs = env0.config.episode_seconds
  rows = perturb_lib.rows(env, a.episodes, secs, a.seed, ["latency_1", "latency_2"])
  print(f"{env_name} ({algo}), {a.episodes} starts, {secs:g} s, native MuJoCo")
  for name, plant in rows.items():
    latency = int(plant.latency_steps[0])
    own = ev.evaluate_exported(env_name, table_over, exported, episodes=a.episodes, seed=a.seed, perturbation=plant)
    oracle = predictor(env, export.numpy_policy(exported), latency)
    kw = dict(episodes=a.episodes, seed=a.seed, perturbation=plant)
    orc = ev.evaluate_exported(env_name, table_over, exported, act=oracle, **kw)
    print(
      f"  {name}: the policy {100 * own['success_rate']:.1f} % (rail {100 * own['rail_rate']:.1f} %); "
      f"policy + predictor (oracle) {100 * orc['success_rate']:.1f} % (rail {100 * orc['rail_rate']:.1f} %)"
    )
  return 0


if __name__ == "__main__":
  sys.exit(main())
