import dataclasses

import jax.numpy as jnp
import numpy as np

from train import cem_swingup as cs
from train import evaluate as ev
from train.throw_catch import _ppo_policy

CAT = "/tmp/s7/cat/double_cartpole_balance-ppo-20261217-110414"
cfg = cs._with_catcher_fields(dataclasses.replace(cs.defaults_for("double_cartpole_swingup"), catcher_run=CAT))
_, _, _, _, cp, _ = ev.load_run(CAT, "best")
catcher = _ppo_policy(cs._catcher_cfg(cfg), 11, 1, cp[0], cp[1], True)
sr = cs.Search(cfg, catcher)
U = cs.interp_knots(jnp.asarray(np.load("/tmp/s9/cem1/knots.npy"), jnp.float32), sr.n)
q_rest = jnp.asarray(cs.hanging(np.zeros((1, 2)))[0])
sc, up = sr.nominal_scores(jnp.asarray(np.load("/tmp/s9/cem1/knots.npy"), jnp.float32)[None], q_rest)
print("nominal score", sc, "up steps", up)
S = sr.record(U, q_rest)
rng = np.random.default_rng(0)
q0s = jnp.asarray(cs.hanging(rng.uniform(-0.1, 0.1, (16, 2))))
th = np.stack([np.load("/tmp/s9/k3_it31.npy"), np.zeros(60)])
sc, held = sr.feedback_scores(U, S, jnp.asarray(th, jnp.float32), q0s)
print(
  "k3 gains: score",
  np.asarray(sc[0]).mean(),
  "held",
  np.asarray(held[0]).mean(),
  "| zero gains: score",
  np.asarray(sc[1]).mean(),
  "held",
  np.asarray(held[1]).mean(),
)
