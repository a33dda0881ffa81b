"""Bank of the states in which a composite hands over (first entry into its region), plus the
`arrival` bank, for retraining the catcher on what the thrower delivers.

    python notes/session8_scripts/handover_bank.py RUN OUT.npy [INIT ...]
"""

import sys

import jax
import numpy as np

import mjx_envs
from mjx_envs import initial_states as inits
from train import evaluate as ev
from train import io as run_io
from train import policies
from train import throw_catch as tc

run, out, *names = sys.argv[1:]
names = names or ["reversed_fall_1s", "reversed_fall"]
algo, cfg, env_name, _, params, step = ev.load_run(run, "best")
(t1, t2), (w1, w2) = tc.handover_limits(cfg)
rows = [inits.DOUBLE["arrival"].bank()]
for i, init in enumerate(names):
  env = mjx_envs.make(env_name, init=init)
  pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
  k0, k1 = jax.random.split(jax.random.PRNGKey(100 + i))
  x0 = jax.vmap(env._init.sample)(jax.random.split(k0, 2048))
  q, v, alive = tc.rollout_states(env, pol, x0, int(round(5.0 / env.dt)), k1)
  th = np.arctan2(np.sin(q[..., 1:3]), np.cos(q[..., 1:3]))
  tip = 0.6 * np.cos(q[..., 1]) + 0.6 * np.cos(q[..., 1] + q[..., 2])
  box = (
    (np.abs(th[..., 0]) < t1)
    & (np.abs(th[..., 1]) < t2)
    & (np.abs(v[..., 1]) < w1)
    & (np.abs(v[..., 2]) < w2)
    & (tip >= cfg.handover_min_tip_m)
    & (alive > 0)
    & (np.abs(q[..., 0]) < 0.8)
  )
  e = np.nonzero(box.any(1))[0]
  f = box[e].argmax(1)
  rows.append(np.concatenate([q[e, f, :1], th[e, f], v[e, f]], 1).astype(np.float32))
  print(f"{init}: {len(e)} hand-over states of 2048 episodes")
run_io.write_npy(out, np.concatenate(rows))
print(out, sum(len(r) for r in rows))
