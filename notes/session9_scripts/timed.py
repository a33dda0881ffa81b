"""Prototype: thrower with a clock observation, frozen catcher (11-dim obs) in the loop."""

import argparse
import json
import os
import pickle
import time

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs import base as brax_base
from brax.training.agents.ppo import networks as ppo_nets
from brax.training.agents.ppo import train as ppo

import mjx_envs
from train import evaluate as ev
from train import policies
from train.throw_catch import hold_test_policy, in_catch_region

p = argparse.ArgumentParser()
p.add_argument("--catcher", default="/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414")
p.add_argument("--reward", default="swingup_catch_alive")
p.add_argument("--init", default="thrower")
p.add_argument("--clock-s", type=float, default=5.0)
p.add_argument("--episode-seconds", type=float, default=10.0)
p.add_argument("--steps", type=int, default=30_000_000)
p.add_argument("--hidden", default="64,64")
p.add_argument("--entropy", type=float, default=0.002)
p.add_argument("--discount", type=float, default=0.99)
p.add_argument("--out", required=True)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--no-catcher", action="store_true")
a = p.parse_args()
os.makedirs(a.out, exist_ok=True)
LIM = ((0.7, 1.0), (3.0, 6.0), 1.08)
over = dict(init=a.init, reward=a.reward, episode_seconds=a.episode_seconds, end_at_rail=True, rail_limit_m=0.95)
if a.clock_s > 0:
  over["clock_s"] = a.clock_s
env = mjx_envs.make("double_cartpole_swingup", **over)
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(a.catcher, "best")
catcher = policies.make_policy(c_algo, c_cfg, 11, 1, c_params)


class HandOver(brax_base.Wrapper):
  def step(self, state, action):
    o = state.obs[..., :11]
    a_c, _ = catcher(o, jax.random.PRNGKey(0))
    use = in_catch_region(o, *LIM[:2], LIM[2])
    if a.no_catcher:
      use = jnp.zeros_like(use)
    return self.env.step(state, jnp.where(use[..., None], a_c, action))


hid = tuple(int(v) for v in a.hidden.split(","))


def factory(observation_size, action_size, preprocess_observations_fn):
  return ppo_nets.make_ppo_networks(
    observation_size,
    action_size,
    preprocess_observations_fn=preprocess_observations_fn,
    policy_hidden_layer_sizes=hid,
    value_hidden_layer_sizes=hid,
  )


log = open(os.path.join(a.out, "log.jsonl"), "a")
t0 = time.time()


def progress(step, m):
  r = {
    "step": int(step),
    "t": time.time() - t0,
    "eval_reward": float(m.get("eval/episode_reward", np.nan)),
    "top": float(m.get("eval/episode_reward/top", np.nan)),
    "len": float(m.get("eval/avg_episode_length", np.nan)),
  }
  print(json.dumps(r), flush=True)
  log.write(json.dumps(r) + "\n")
  log.flush()


saved = {}


def params_fn(step, make_policy, params):
  saved["p"] = params
  with open(os.path.join(a.out, "params.pkl"), "wb") as f:
    pickle.dump(jax.device_get(params), f)


make_inf, params, _ = ppo.train(
  environment=HandOver(env),
  num_timesteps=a.steps,
  num_evals=11,
  episode_length=env.episode_length,
  network_factory=factory,
  seed=a.seed,
  progress_fn=progress,
  policy_params_fn=params_fn,
  num_envs=512,
  unroll_length=20,
  batch_size=512,
  num_minibatches=8,
  num_updates_per_batch=4,
  discounting=a.discount,
  learning_rate=3e-4,
  max_grad_norm=1.0,
  entropy_cost=a.entropy,
  normalize_observations=True,
  reward_scaling=1.0,
  num_eval_envs=128,
)
inf = make_inf(params, deterministic=True)


def composite(obs, key):
  o = obs[..., :11]
  a_t, _ = inf(obs, key)
  a_c, _ = catcher(o, key)
  use = in_catch_region(o, *LIM[:2], LIM[2])
  if a.no_catcher:
    use = jnp.zeros_like(use)
  return jnp.where(use[..., None], a_c, a_t), {}


test_over = {"clock_s": a.clock_s} if a.clock_s > 0 else {}
res = {}
for init, sec, hold, n in (("swingup_noise", 30, 20, 100), ("thrower", 15, 5, 128)):
  r = hold_test_policy(
    "double_cartpole_swingup", test_over, composite, episodes=n, init=init, seconds=sec, hold_min_s=hold, seed=40000
  )
  res[init] = {k: r[k] for k in ("success_rate", "upright_held_rate", "rail_rate")}
  print(init, sec, hold, res[init], flush=True)
json.dump(
  {"args": vars(a), "hold": res, "wall_s": time.time() - t0}, open(os.path.join(a.out, "result.json"), "w"), indent=1
)
