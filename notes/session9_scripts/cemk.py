"""CEM over time-varying linear feedback gains K(t) around a fixed open-loop nominal (model-free)."""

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
p.add_argument("--knots", default="/tmp/s9/cem1/knots.npy")
p.add_argument("--ff-steps", type=int, default=80)
p.add_argument("--kknots", type=int, default=10)
p.add_argument("--pop", type=int, default=512)
p.add_argument("--elite", type=int, default=48)
p.add_argument("--starts", type=int, default=16)
p.add_argument("--noise", type=float, default=0.1)
p.add_argument("--iters", type=int, default=100)
p.add_argument("--std0", type=float, default=1.0)
p.add_argument("--seconds", type=float, default=8.0)
p.add_argument("--out", required=True)
p.add_argument("--init", default=None)
a = p.parse_args()
os.makedirs(a.out, exist_ok=True)
CAT = "/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414"
LIM = ((0.7, 1.0), (3.0, 6.0), 1.08)
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(CAT, "best")
catcher = policies.make_policy(c_algo, c_cfg, 11, 1, c_params)
env = mjx_envs.make("double_cartpole_swingup", end_at_rail=True, rail_limit_m=0.95)
ff = a.ff_steps
T = int(round(a.seconds / env.dt))
l = env._l1 + env._l2
k = np.load(a.knots)
U = jnp.interp(jnp.arange(ff), jnp.linspace(0, ff - 1, len(k)), jnp.asarray(k, jnp.float32))


def st(obs):
  return jnp.stack([obs[..., 0], obs[..., 2], obs[..., 4], obs[..., 1], obs[..., 3], obs[..., 5]], -1)


def nominal():
  s = env.reset_to(jnp.array([0.0, -np.pi, 0.0]), jnp.zeros(3))

  def body(s, t):
    a_c, _ = catcher(s.obs, jax.random.PRNGKey(0))
    use = in_catch_region(s.obs, *LIM[:2], LIM[2])
    s2 = env.step(s, jnp.where(use, a_c[0], U[t])[None])
    return s2, st(s.obs)

  _, S = jax.lax.scan(body, s, jnp.arange(ff))
  return S


SN = jax.jit(nominal)()


def gains(theta):  # (kknots, 6) -> (ff, 6)
  tk = jnp.linspace(0, ff - 1, a.kknots)
  return jax.vmap(lambda col: jnp.interp(jnp.arange(ff), tk, col), in_axes=1, out_axes=1)(theta)


SCALE = jnp.array([1.0, 3.0, 3.0, 0.3, 0.3, 0.3])


def rollout(theta, q0):
  K = gains(theta.reshape(a.kknots, 6)) * SCALE
  s = env.reset_to(q0, jnp.zeros(3))

  def body(c, t):
    s, alive = c
    a_c, _ = catcher(s.obs, jax.random.PRNGKey(0))
    use = in_catch_region(s.obs, *LIM[:2], LIM[2])
    tt = jnp.minimum(t, ff - 1)
    e = st(s.obs) - SN[tt]
    e = e.at[1].set(jnp.arctan2(jnp.sin(e[1]), jnp.cos(e[1]))).at[2].set(jnp.arctan2(jnp.sin(e[2]), jnp.cos(e[2])))
    u_ff = jnp.where(t < ff, jnp.clip(U[tt] + K[tt] @ e, -1, 1), 0.0)
    s2 = env.step(s, jnp.where(use, a_c[0], u_ff)[None])
    alive2 = alive * (1 - s2.done)
    up = (s2.obs[10] > 0.95 * l) * alive2
    return (s2, alive2), (up, (s2.obs[10] + l) * alive2)

  _, (up, y) = jax.lax.scan(body, (s, jnp.float32(1)), jnp.arange(T))
  return up.sum() + 0.01 * y.sum(), up.sum()


score = jax.jit(jax.vmap(jax.vmap(rollout, in_axes=(None, 0)), in_axes=(0, None)))
rng = np.random.default_rng(0)
D = a.kknots * 6
mean = np.load(a.init) if a.init else np.zeros(D)
std = np.full(D, a.std0)
log = open(os.path.join(a.out, "log.jsonl"), "w")
t0 = time.time()
for it in range(a.iters):
  q0 = np.zeros((a.starts, 3))
  q0[:, 1] = -np.pi
  q0[:, 1:] += rng.uniform(-a.noise, a.noise, (a.starts, 2))
  pop = mean + std * rng.standard_normal((a.pop, D))
  pop[0] = mean
  sc, up = map(np.asarray, score(jnp.asarray(pop, jnp.float32), jnp.asarray(q0, jnp.float32)))
  held = (up >= 0.5 * (T - 60)).mean(1)  # rough: upright most of the time after 3 s
  m = sc.mean(1)
  el = np.argsort(-m)[: a.elite]
  mean = 0.7 * pop[el].mean(0) + 0.3 * mean
  std = np.maximum(0.7 * pop[el].std(0) + 0.3 * std, 0.05)
  r = {
    "it": it,
    "t": round(time.time() - t0),
    "mean_cand_up": float(up[0].mean()),
    "mean_cand_held": float(held[0]),
    "best_up": float(up[el[0]].mean()),
    "best_held": float(held[el[0]]),
    "std": float(std.mean()),
  }
  print(json.dumps(r), flush=True)
  log.write(json.dumps(r) + "\n")
  np.save(os.path.join(a.out, "theta.npy"), mean)
