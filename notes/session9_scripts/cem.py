"""Model-free episodic search: CEM over an open-loop swing-up, catcher (PPO) in the loop."""

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import policies
from train.throw_catch import in_catch_region

p = argparse.ArgumentParser()
p.add_argument("--catcher", default="/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414")
p.add_argument("--ff-steps", type=int, default=60)
p.add_argument("--knots", type=int, default=30)
p.add_argument("--pop", type=int, default=256)
p.add_argument("--starts", type=int, default=4)
p.add_argument("--noise", type=float, default=0.0, help="start noise on θ1, θ2 (U(-n, n))")
p.add_argument("--iters", type=int, default=60)
p.add_argument("--elite", type=int, default=32)
p.add_argument("--seconds", type=float, default=10.0)
p.add_argument("--out", required=True)
p.add_argument("--seed", type=int, default=0)
p.add_argument("--std0", type=float, default=0.6)
p.add_argument("--fixed-starts", action="store_true")
p.add_argument("--std-floor", type=float, default=0.05)
p.add_argument("--init", default=None, help="npy of knots to start the mean from")
a = p.parse_args()
os.makedirs(a.out, exist_ok=True)
LIM = ((0.7, 1.0), (3.0, 6.0), 1.08)
env = mjx_envs.make("double_cartpole_swingup", end_at_rail=True, rail_limit_m=0.95)
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(a.catcher, "best")
catcher = policies.make_policy(c_algo, c_cfg, 11, 1, c_params)
T = int(round(a.seconds / env.dt))
l = env._l1 + env._l2


def ff_actions(knots):
  tk = jnp.linspace(0, a.ff_steps - 1, a.knots)
  return jnp.interp(jnp.arange(a.ff_steps), tk, knots)


def rollout(knots, q0):
  u = ff_actions(knots)
  s = env.reset_to(q0, jnp.zeros(3))

  def body(c, t):
    s, alive = c
    a_c, _ = catcher(s.obs, jax.random.PRNGKey(0))
    use = in_catch_region(s.obs, *LIM[:2], LIM[2])
    act = jnp.where(use, a_c[0], jnp.where(t < a.ff_steps, u[jnp.minimum(t, a.ff_steps - 1)], 0.0))
    s2 = env.step(s, act[None])
    alive2 = alive * (1.0 - s2.done)
    up = (s2.obs[10] > 0.95 * l).astype(jnp.float32) * alive2
    top = s2.metrics.get("reward/top", 0.0)
    y = (s2.obs[10] + l) * alive2
    return (s2, alive2), (up, y)

  _, (up, y) = jax.lax.scan(body, (s, jnp.float32(1.0)), jnp.arange(T))
  # score: upright steps, plus a small tip-height term to guide the search early
  return up.sum() + 0.01 * y.sum() + 5.0 * y.max() / (2 * l), up


score_pop = jax.jit(jax.vmap(jax.vmap(rollout, in_axes=(None, 0)), in_axes=(0, None)))
rng = np.random.default_rng(a.seed)
mean = np.load(a.init) if a.init else np.zeros(a.knots)
std = np.full(a.knots, a.std0)
best, best_s = mean.copy(), -1e9
t0 = time.time()
log = open(os.path.join(a.out, "log.jsonl"), "w")
for it in range(a.iters):
  if not (a.fixed_starts and it > 0):
    q0 = np.zeros((a.starts, 3))
    q0[:, 1] = -np.pi
    q0[:, 1:] += rng.uniform(-a.noise, a.noise, (a.starts, 2))
  if a.noise == 0:
    q0 = q0[:1]
  pop = np.clip(mean + std * rng.standard_normal((a.pop, a.knots)), -1, 1)
  pop[0] = best
  sc, up = score_pop(jnp.asarray(pop, jnp.float32), jnp.asarray(q0, jnp.float32))
  sc = np.asarray(sc).mean(1)
  upf = np.asarray(up).sum(-1).mean(1)
  el = np.argsort(-sc)[: a.elite]
  mean = 0.8 * pop[el].mean(0) + 0.2 * mean
  std = np.maximum(0.8 * pop[el].std(0) + 0.2 * std, a.std_floor)
  if not a.fixed_starts:
    best_s = -1e9  # new starts each iteration: re-score the carried best
  if sc[el[0]] > best_s:
    best_s, best = sc[el[0]], pop[el[0]].copy()
  r = {
    "it": it,
    "t": round(time.time() - t0, 1),
    "best": float(best_s),
    "elite_mean": float(sc[el].mean()),
    "best_up_steps": float(upf[el[0]]),
    "of": T,
    "std": float(std.mean()),
  }
  print(json.dumps(r), flush=True)
  log.write(json.dumps(r) + "\n")
np.save(os.path.join(a.out, "knots.npy"), best)
