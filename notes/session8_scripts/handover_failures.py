"""Where does a throw-catch composite lose the poles: before the hand-over or after it?

    python notes/session8_scripts/handover_failures.py RUN [--init reversed_fall_1s]

Rolls the run's composite (thrower + its catcher, the run's hand-over region) from 256 starts
of --init for 15 s on the task as registered and splits the episodes into: held (tip above
0.95 x 1.2 m the last 5 s), never handed over (the state never entered the region), and
handed over but dropped; for the dropped ones it prints the state at the first hand-over
beside the held ones'.
"""

import sys

import jax
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import policies
from train import throw_catch as tc

run = sys.argv[1]
init = sys.argv[sys.argv.index("--init") + 1] if "--init" in sys.argv else "reversed_fall_1s"
algo, cfg, env_name, _, params, step = ev.load_run(run, "best")
env = mjx_envs.make(env_name, init=init)
pol = policies.make_policy(algo, cfg, env.observation_size, env.action_size, params)
k0, k1 = jax.random.split(jax.random.PRNGKey(7))
x0 = jax.vmap(env._init.sample)(jax.random.split(k0, 256))
T = int(round(15.0 / env.dt))
q, v, alive = tc.rollout_states(env, pol, x0, T, k1)
th = np.arctan2(np.sin(q[..., 1:3]), np.cos(q[..., 1:3]))
tip = 0.6 * np.cos(q[..., 1]) + 0.6 * np.cos(q[..., 1] + q[..., 2])
(t1, t2), (w1, w2) = tc.handover_limits(cfg)
box = (
  (np.abs(th[..., 0]) < t1)
  & (np.abs(th[..., 1]) < t2)
  & (np.abs(v[..., 1]) < w1)
  & (np.abs(v[..., 2]) < w2)
  & (tip >= (cfg.handover_min_tip_m or -9))
)
held = (tip[:, -100:] > 0.95 * 1.2).all(1) & (alive[:, -1] > 0)
entered = box.any(1)
print(
  f"{run} ckpt {step:,}, {init}: held {held.mean():.1%}, never handed over "
  f"{(~entered).mean():.1%}, handed over and dropped {(entered & ~held).mean():.1%}"
)
first = box.argmax(1)
idx = np.arange(len(first))
st = np.concatenate([q[idx, first, :1], th[idx, first], v[idx, first]], 1)
names = ["x", "th1", "th2", "xd", "w1", "w2"]
for lab, m in (("held", held & entered), ("dropped", entered & ~held)):
  if m.any():
    med = np.median(np.abs(st[m]), 0)
    print(
      f"  {lab:8s} |state| median at first hand-over: "
      + ", ".join(f"{n} {x:.2f}" for n, x in zip(names, med))
      + f"; hand-over at t = {np.median(first[m]) * env.dt:.2f} s; share of time in the region {box[m].mean():.2f}"
    )
