import hashlib
import json
import sys

import jax
import numpy as np

import mjx_envs
from models import dynamics as dyn
from train import pilco

LOG = []


def h(x):
  leaves = jax.tree_util.tree_leaves(x)
  m = hashlib.sha1()
  for l in leaves:
    a = np.asarray(l)
    m.update(a.tobytes())
  return m.hexdigest()[:10]


def wrap(obj, name):
  f = getattr(obj, name)

  def g(*a, **k):
    out = f(*a, **k)
    LOG.append((name, h([x for x in a if not isinstance(x, pilco.Loop)]), h(out)))
    return out

  setattr(obj, name, g)


wrap(dyn, "fit")
for n in ("traj_search", "tracking", "trial_of", "trial_bias", "traj_cost"):
  wrap(pilco.Loop, n)
orig_rt = pilco.random_transitions


def rt(*a, **k):
  out = orig_rt(*a, **k)
  LOG.append(("random_transitions", "", h(out)))
  return out


pilco.random_transitions = rt

cfg = pilco.defaults_for("double_cartpole_swingup")
import dataclasses

cfg = dataclasses.replace(cfg, iterations=int(sys.argv[2]), upper_bound=False, video=False, seed=1)
env = mjx_envs.make(cfg.env)
res = pilco.run_loop(cfg, env, jax.random.PRNGKey(cfg.seed), log=print)
json.dump(LOG, open(sys.argv[1], "w"), indent=0)
for r in LOG:
  print(r)
