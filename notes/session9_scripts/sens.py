import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import policies
from train.throw_catch import in_catch_region

knots = np.load(sys.argv[1])
ff = int(sys.argv[2])
CAT = "/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414"
LIM = ((0.7, 1.0), (3.0, 6.0), 1.08)
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(CAT, "best")
catcher = policies.make_policy(c_algo, c_cfg, 11, 1, c_params)
env = mjx_envs.make("double_cartpole_swingup", clock_s=ff * 0.05)
u = jnp.interp(jnp.arange(ff), jnp.linspace(0, ff - 1, len(knots)), jnp.asarray(knots, jnp.float32))


def pol(obs):
  o = obs[:11]
  a_c, _ = catcher(o, jax.random.PRNGKey(0))
  use = in_catch_region(o, *LIM[:2], LIM[2])
  c = obs[11]
  idx = jnp.clip(jnp.round(c * ff).astype(jnp.int32), 0, ff - 1)
  return jnp.where(use, a_c[0], jnp.where(c < 1 - 1e-6, u[idx], 0.0)), use


def roll(q0):
  s = env.reset_to(q0, jnp.zeros(3))

  def body(s, _):
    a, use = pol(s.obs)
    s2 = env.step(s, a[None])
    return s2, (s2.obs[10], use, s2.data.qpos[0])

  _, (y, use, x) = jax.lax.scan(body, s, None, length=400)
  return y, use, x


R = jax.jit(jax.vmap(roll))
rng = np.random.default_rng(0)
for n in (0.0, 0.001, 0.003, 0.01, 0.03, 0.1):
  q0 = np.zeros((64, 3))
  q0[:, 1] = -np.pi
  q0[:, 1:] += rng.uniform(-n, n, (64, 2))
  y, use, x = map(np.asarray, R(jnp.asarray(q0, jnp.float32)))
  held = (y[:, 200:] > 1.14).all(1) & (np.abs(x).max(1) < 0.99)
  first = np.where(use.any(1), use.argmax(1), -1)
  print(
    f"noise {n}: held last 10 of 20 s {100 * held.mean():.0f} %, handed over {100 * (first >= 0).mean():.0f} %, median first hand-over step {np.median(first[first >= 0]) if (first >= 0).any() else -1}"
  )
