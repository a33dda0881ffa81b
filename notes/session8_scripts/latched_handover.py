"""Does a *latched* hand-over help? The catcher keeps control from its first entry into the
region until the tip drops below --release-m (then the thrower again, until the next entry),
against the stateless rule (catcher only while inside the region).

    python notes/session8_scripts/latched_handover.py THROWER_RUN CATCHER_RUN [--init reversed_fall_1s] [--release-m 0.9]

THROWER_RUN: a throw_catch run (its region is used); CATCHER_RUN: a PPO balance run.
256 starts, 15 s, task as registered; held = tip above 0.95 x 1.2 m for the last 5 s.
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import policies
from train import throw_catch as tc

thr_run, cat_run = sys.argv[1], sys.argv[2]
arg = lambda k, d: sys.argv[sys.argv.index(k) + 1] if k in sys.argv else d
init, release = arg("--init", "reversed_fall_1s"), float(arg("--release-m", "0.9"))
algo, cfg, env_name, _, params, _ = ev.load_run(thr_run, "best")
env = mjx_envs.make(env_name, init=init)
thrower = tc._ppo_policy(cfg, env.observation_size, 1, params[0], params[1], True)
c_algo, c_cfg, _, _, c_params, _ = ev.load_run(cat_run, "best")
catcher = policies.make_policy(c_algo, c_cfg, env.observation_size, 1, c_params)
lims = tc.handover_limits(cfg)


def episode(x, key, latched):
  s = env.reset_to(x[:3], x[3:])

  def body(c, k):
    s, alive, latch = c
    inside = tc.in_catch_region(s.obs, *lims, cfg.handover_min_tip_m)
    latch = jnp.where(latched, (latch | inside) & (s.obs[10] >= release), inside)
    a = jnp.where(latch, catcher(s.obs, k)[0], thrower(s.obs, k)[0])
    s2 = env.step(s, jnp.clip(a, -1.0, 1.0))
    s2 = jax.tree.map(lambda n, o: jnp.where(alive > 0, n, o), s2, s)
    return (s2, alive * (1.0 - s2.done), latch), (s2.obs[10], alive)

  _, (tip, alive) = jax.lax.scan(
    body, (s, jnp.float32(1.0), jnp.bool_(False)), jax.random.split(key, int(round(15.0 / env.dt)))
  )
  return jnp.all(tip[-100:] > 0.95 * 1.2) & (alive[-1] > 0)


k0, k1 = jax.random.split(jax.random.PRNGKey(11))
x0 = jax.vmap(env._init.sample)(jax.random.split(k0, 256))
keys = jax.random.split(k1, 256)
for latched in (False, True):
  held = jax.jit(jax.vmap(lambda x, k: episode(x, k, latched)))(x0, keys)
  print(
    f"{init}, {'latched (release below %.2f m)' % release if latched else 'stateless'}: "
    f"held {float(np.mean(np.asarray(held))):.1%} of 256"
  )
