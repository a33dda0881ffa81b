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
p.add_argument("--reward", default="swingup_top_alive")
p.add_argument("--init", default="swingup_noise")
p.add_argument("--clock-s", type=float, default=5.0)
p.add_argument("--episode-seconds", type=float, default=10.0)
p.add_argument("--steps", type=int, default=30_000_000)
p.add_argument("--hidden", default="64,64")
p.add_argument("--entropy", type=float, default=0.002)
p.add_argument("--discount", type=float, default=0.99)
p.add_argument("--out", required=True)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--no-catcher", action="store_true")
p.add_argument("--knots", required=True)
p.add_argument("--ff-steps", type=int, default=80)
p.add_argument("--beta", type=float, default=0.2)
p.add_argument("--track-weight", type=float, default=1.0)
a = p.parse_args()
os.makedirs(a.out, exist_ok=True)
LIM = ((0.7, 1.0), (3.0, 6.0), 1.08)
over = dict(init=a.init, reward=a.reward, episode_seconds=a.episode_seconds, end_at_rail=True, rail_limit_m=0.95)
a.clock_s = a.ff_steps * 0.05
over["clock_s"] = a.clock_s
_k = np.load(a.knots)
U = jnp.interp(jnp.arange(a.ff_steps), jnp.linspace(0, a.ff_steps - 1, len(_k)), jnp.asarray(_k, jnp.float32))


def thrower_action(obs, res):
  c = obs[..., 11]
  idx = jnp.clip(jnp.round(c * a.ff_steps).astype(jnp.int32), 0, a.ff_steps - 1)
  a_ff = jnp.where(c < 1.0 - 1e-6, U[idx], 0.0)
  return jnp.clip(a_ff[..., None] + a.beta * res, -1.0, 1.0)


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
    ns = self.env.step(state, jnp.where(use[..., None], a_c, thrower_action(state.obs, action)))
    return ns.replace(reward=ns.reward + track_bonus(ns.obs) * (1.0 - ns.done))


# nominal: the open loop (+ catcher in its region) from hanging still, as executed
_e0 = mjx_envs.make("double_cartpole_swingup", **over)


def _nom_body(st, _):
  o = st.obs[:11]
  a_c, _ = catcher(o, jax.random.PRNGKey(0))
  use = in_catch_region(o, *LIM[:2], LIM[2])
  act = jnp.where(use[None], a_c, thrower_action(st.obs, jnp.zeros(1)))
  st2 = _e0.step(st, act)
  return st2, st2.obs


_s0 = _e0.reset_to(jnp.array([0.0, -np.pi, 0.0]), jnp.zeros(3))
_, NOM = jax.jit(lambda s: jax.lax.scan(_nom_body, s, None, length=a.ff_steps))(_s0)
NOM = jnp.concatenate([_s0.obs[None], NOM])[:, :6]  # obs rows at t = 0..ff
print("nominal tip at end of ff:", float(jnp.asarray(_e0.tip_height(jnp.array([0.0, 0.0, 0.0])))), flush=True)
SIG = jnp.array([0.2, 1.0, 0.2, 2.0, 0.2, 2.0])  # x, ẋ, θ1, θ̇1, θ2, θ̇2


def track_bonus(obs):
  c = obs[..., 11]
  idx = jnp.clip(jnp.round(c * a.ff_steps).astype(jnp.int32), 0, a.ff_steps)
  d = obs[..., :6] - NOM[idx]
  d = d.at[..., 2].set(jnp.arctan2(jnp.sin(d[..., 2]), jnp.cos(d[..., 2])))
  d = d.at[..., 4].set(jnp.arctan2(jnp.sin(d[..., 4]), jnp.cos(d[..., 4])))
  return jnp.where(c < 1.0 - 1e-6, a.track_weight * jnp.exp(-jnp.sum((d / SIG) ** 2, -1)), 0.0)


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
  with open(os.path.join(a.out, f"params_{int(step)}.pkl"), "wb") as f:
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
  a_t = thrower_action(obs, a_t)
  use = in_catch_region(o, *LIM[:2], LIM[2])
  if a.no_catcher:
    use = jnp.zeros_like(use)
  return jnp.where(use[..., None], a_c, a_t), {}


test_over = {"clock_s": a.clock_s} if a.clock_s > 0 else {}
res = {}
for init, sec, hold, n in (("swingup_noise", 30, 20, 100), ("thrower", 30, 20, 100), ("swingup", 30, 20, 1)):
  r = hold_test_policy(
    "double_cartpole_swingup", test_over, composite, episodes=n, init=init, seconds=sec, hold_min_s=hold, seed=40000
  )
  res[init] = {k: r[k] for k in ("success_rate", "upright_held_rate", "rail_rate")}
  print(init, sec, hold, res[init], flush=True)
json.dump(
  {"args": vars(a), "hold": res, "wall_s": time.time() - t0}, open(os.path.join(a.out, "result.json"), "w"), indent=1
)
