"""What does a thrower deliver at the top, and does a catcher hold it?

    python notes/session7_scripts/arrivals.py THROWER_RUN CATCHER_RUN [--tip 1.08]

Rolls the thrower alone from 128 hanging starts (15 s, task as registered),
takes every state where the tip first rises through --tip (each pass), prints
their speed percentiles beside the 'arrival' bank's, then starts the catcher
from those states on double_cartpole_balance (30 s) and prints the share held.
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from mjx_envs import initial_states as inits
from train import evaluate as ev
from train import policies, throw_catch


def roll(env, pol, x0, n_steps, key):
  return throw_catch.rollout_states(env, pol, x0, n_steps, key)


thr, cat = sys.argv[1], sys.argv[2]
h = float(sys.argv[sys.argv.index("--tip") + 1]) if "--tip" in sys.argv else 1.08
algo, cfg, env_name, _, params, _ = ev.load_run(thr, "best")
env = mjx_envs.make(env_name, init="swingup_noise")
pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
x0 = jax.vmap(env._init.sample)(jax.random.split(jax.random.PRNGKey(7), 128))
q, v, _ = roll(env, pol, x0, 300, jax.random.PRNGKey(8))
tip = 0.6 * np.cos(q[..., 1]) + 0.6 * np.cos(q[..., 1] + q[..., 2])
cross = (tip[:, 1:] >= h) & (tip[:, :-1] < h)
e, t = np.nonzero(cross)
th = np.arctan2(np.sin(q[..., 1:3]), np.cos(q[..., 1:3]))
states = np.concatenate([q[e, t + 1, :1], th[e, t + 1], v[e, t + 1]], axis=1).astype(np.float32)
print(f"{len(states)} passes through tip {h} in 128 episodes ({cross.any(1).mean() * 100:.0f} % of episodes)")
bank = inits.DOUBLE["arrival"].bank()
tipb = 0.6 * np.cos(bank[:, 1]) + 0.6 * np.cos(bank[:, 1] + bank[:, 2])
near = bank[np.abs(tipb - h) < 0.02]
for name, s in (("thrower", states), ("bank near h", near)):
  print(
    f"  {name:12s} "
    + "  ".join(
      f"|{k}| p50/p90 {np.percentile(abs(s[:, i]), 50):.2f}/{np.percentile(abs(s[:, i]), 90):.2f}"
      for i, k in ((0, "x"), (1, "th1"), (2, "th2"), (3, "xd"), (4, "w1"), (5, "w2"))
    )
  )
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(cat, "best")
benv = mjx_envs.make("double_cartpole_balance", episode_seconds=30.0)
cpol = policies.make_policy(c_algo, c_cfg, benv.observation_size, benv.action_size, c_params)
for name, s in (("thrower", states), ("bank near h", near)):
  s = s[np.abs(s[:, 0]) < 0.9][:256]
  _, _, alive = roll(benv, cpol, jnp.asarray(s), 600, jax.random.PRNGKey(9))
  print(f"catcher holds {100 * alive[:, -1].mean():.1f} % of {len(s)} {name} states for 30 s")
