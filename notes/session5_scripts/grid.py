import math
import sys

import jax.numpy as jnp
import numpy as np

import mjx_envs
from train import evaluate as ev
from train import pilco

for run in sys.argv[1:]:
  algo, cfg, env_name, over, params, step = ev.load_run(run)
  pol = pilco.controller_params(pilco.restore_params(params))
  env = mjx_envs.make(env_name, init="swingup_noise")
  g = np.linspace(-0.1, 0.1, 11)
  a, b = np.meshgrid(g, g, indexing="ij")
  z = np.zeros(a.size)
  s0 = jnp.asarray(np.stack([z, -math.pi + a.ravel(), b.ravel(), z, z, z], 1), jnp.float32)
  S, A = pilco.rollout_real(env, cfg, pol, s0, 100)
  up = pilco.upright_at_end(pilco.Geometry(env), np.asarray(S), env.dt).reshape(11, 11)
  print(run.split("/")[3], "rows: theta1 offset -0.1..0.1; cols: theta2 offset -0.1..0.1; pass", up.mean())
  for i in range(11):
    print("  %+.2f " % g[i] + "".join("." if u else "X" for u in up[i]))
