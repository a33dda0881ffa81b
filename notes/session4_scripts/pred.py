import sys

import jax
import jax.numpy as jnp
import numpy as np

from models import dynamics as dyn
from train import evaluate as ev
from train import io as run_io
from train import pilco

run = sys.argv[1]
algo, cfg, env_name, over, params, step = ev.load_run(run)
_, ck = ev.pick_checkpoint(run, "last")
raw = run_io.load_checkpoint(ck)
m = raw["model"]
model = {
  "net": jax.tree.map(jnp.asarray, m["net"]),
  "norm": dyn.Normaliser(**{k: jnp.asarray(v) for k, v in m["norm"].items()}),
}
pol = pilco.controller_params(pilco.restore_params(params))
out = ev.evaluate_policy(
  env_name,
  {k: v for k, v in over.items() if k != "init"},
  pilco.make_policy(cfg, 11, 1, params),
  episodes=100,
  init="swingup_noise",
  seconds=30.0,
  seed=cfg.seed + 10_000,
)
env = out["_env"]
tr = out["_traj"]
q0, v0 = tr["qpos0"], tr.get("qvel0")
print(q0.shape, None if v0 is None else v0.shape)
s0 = jnp.concatenate([jnp.asarray(q0), jnp.zeros_like(jnp.asarray(q0)) if v0 is None else jnp.asarray(v0)], axis=1)
geom = pilco.Geometry(env)
f = pilco.model_step(cfg, model)


def roll(s):
  def body(s, _):
    a = pilco.act(cfg, pol, pilco.obs_from_state(geom, s))
    s2 = f(s, a)
    return s2, s2

  _, S = jax.lax.scan(body, s, None, length=int(10 / env.dt))
  return S


S = np.asarray(jax.jit(jax.vmap(roll))(s0))
rail_p = np.abs(S[..., 0]).max(1) >= 0.99
tip = geom.l1 * np.cos(S[..., 1]) + geom.l2 * np.cos(S[..., 1] + S[..., 2])
up_p = (tip[:, -20:] > 0.95 * (geom.l1 + geom.l2)).all(1)
q = tr["qpos"]
rail_r = np.abs(q[..., 0]).max(1) >= env.mj_model.jnt_range[0, 1] - ev.RAIL_MARGIN_M
print("model-predicted success", (up_p & ~rail_p).mean(), "pred rail", rail_p.mean(), "real rail", rail_r.mean())
print("real-rail episodes:", np.where(rail_r)[0], "pred-rail episodes:", np.where(rail_p)[0])
print("pred max|x| of real-rail eps", np.abs(S[rail_r, :, 0]).max(1))
dcfg = cfg.dynamics_config()


def disagree(s):
  def body(s, _):
    a = pilco.act(cfg, pol, pilco.obs_from_state(geom, s))
    allp = dyn.predict_all(dcfg, model, s, a)  # (E, 6)
    s2 = f(s, a)
    return s2, jnp.var(allp, axis=0)

  _, V = jax.lax.scan(body, s, None, length=int(5 / env.dt))
  return V


V = np.asarray(jax.jit(jax.vmap(disagree))(s0))  # (B, T, 6)
# normalise per dim by the normaliser's delta std
sc = np.asarray(model["norm"][3]) ** 2
score = (V / sc).sum(axis=(1, 2))
order = np.argsort(-score)
print("rank of real-rail eps by disagreement:", [int(np.where(order == i)[0][0]) for i in np.where(rail_r)[0]])
print("score pct 50/90/max", np.percentile(score, [50, 90, 100]), "fail scores", score[rail_r])
for i in np.where(rail_r)[0][:2]:
  print("ep", i, "real x:", np.round(q[i, 4::5, 0][:12], 2))
  print("ep", i, "modl x:", np.round(S[i, 4::5, 0][:12], 2))
  print("ep", i, "real th1:", np.round(q[i, 4::5, 1][:12], 2))
  print("ep", i, "modl th1:", np.round(S[i, 4::5, 1][:12], 2))
ok = np.where(~rail_r)[0][0]
print("ok ep", ok, "real x:", np.round(q[ok, 4::5, 0][:12], 2))
print("ok ep modl x:", np.round(S[ok, 4::5, 0][:12], 2))
# one-step model error along the real trajectory of the first failed episode
i = np.where(rail_r)[0][0]

qv = np.concatenate([q[i], np.zeros_like(q[i])], 1)
a_real = tr["actions"][i] if "actions" in tr else None
print("traj keys", list(tr.keys()))
fail = np.where(rail_r)[0][:3]
Sr, Ar = pilco.rollout_real(env, cfg, pol, s0[fail], 60)
Sr, Ar = np.asarray(Sr), np.asarray(Ar)
pred = np.asarray(jax.vmap(jax.vmap(f))(jnp.asarray(Sr[:, :-1]), jnp.asarray(Ar)))
err = pred - Sr[:, 1:]
np.set_printoptions(precision=3, suppress=True, linewidth=200)
print("one-step |err| max per dim over 3 s:", np.abs(err).max(axis=(0, 1)))
print("one-step |err| per 0.25 s, ep0, xdot dim:", np.abs(err[0, :, 3]).reshape(-1, 5).max(1))
print("one-step |err| per 0.25 s, ep0, th1dot:", np.abs(err[0, :, 4]).reshape(-1, 5).max(1))
print("real actions ep0 per step 20-40:", Ar[0, 20:40, 0])
print("model-rollout actions ep0:", end=" ")


def roll_a(s):
  def body(s, _):
    a = pilco.act(cfg, pol, pilco.obs_from_state(geom, s))
    return f(s, a), a

  return jax.lax.scan(body, s, None, length=60)[1]


Am = np.asarray(jax.vmap(roll_a)(s0[fail]))
print(Am[0, 20:40, 0])
