import math

import jax
import numpy as np

from train import pilco

for seed in (3, 1):
  key = jax.random.PRNGKey(seed)
  k_data, k_fit, k_pol, k_loop = jax.random.split(key, 4)
  out = []
  for it in range(12):
    k_loop, k_s, k_t, k_f, k_e = jax.random.split(k_loop, 5)
    s = np.asarray(pilco.hanging_starts(k_t, 1, 0.1))[0]
    out.append((round(float(s[1] + math.pi), 3), round(float(s[2]), 3)))
  print(seed, out)
