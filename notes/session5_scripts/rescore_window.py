"""Time-indexed / windowed TVLQR tracking vs the nearest-step lookup, on saved pilco runs."""

import sys

import jax
import jax.numpy as jnp
import numpy as np

import mjx_envs
from models import trajopt as to
from train import evaluate as ev
from train import pilco


def make_rollout(env, cfg, pol, mode, w, n_steps):
  geom = pilco.Geometry(env)
  wts = 1.0 / jnp.asarray(cfg.track_scale, jnp.float32) ** 2
  T = pol["U"].shape[0]

  def index(e, t, kp):
    u_lqr = jnp.clip(-pol["K"] @ e, -1.0, 1.0)
    near = e @ pol["P"] @ e < cfg.lqr_switch
    if mode == "nearest":
      k, _ = to.nearest_index(pol["S"][:T], e, wts, pilco.ANGLE_DIMS)
      return k
    elif mode == "time":
      return jnp.minimum(t, T - 1)
    else:  # window around t
      idx = jnp.arange(T)
      err = to.state_error(e[None], pol["S"][:T], pilco.ANGLE_DIMS)
      d = jnp.sum(wts * err**2, -1)
      c = jnp.minimum(t, T - 1)
      if mode == "mono":
        ok = (idx >= kp) & (idx <= kp + w)
      else:
        ok = jnp.abs(idx - c) <= w
        if mode == "winf":
          ok = ok | (t >= T)
      k = jnp.argmin(jnp.where(ok, d, jnp.inf))
      return k

  def act(obs, t, kp):
    e = pilco.state_from_obs(obs)
    u_lqr = jnp.clip(-pol["K"] @ e, -1.0, 1.0)
    near = e @ pol["P"] @ e < cfg.lqr_switch
    k = index(e, t, kp)
    ee = to.state_error(e, pol["S"][k], pilco.ANGLE_DIMS)
    u_far = jnp.clip(pol["U"][k] - pol["Kt"][k] @ ee, -1.0, 1.0)
    return jnp.where(near, u_lqr, u_far), k

  def one(q0, v0):
    s = env.reset_to(q0, v0)

    def body(c, _):
      s, alive, t, kp = c
      a, kp = act(s.obs, t, kp)
      s2 = env.step(s, a)
      s2 = jax.tree.map(lambda n, o: jnp.where(alive, n, o), s2, s)
      return (s2, alive * (1.0 - s2.done), t + 1, kp), dict(qpos=s2.data.qpos, action=a, alive=alive)

    _, out = jax.lax.scan(body, (s, jnp.float32(1.0), jnp.int32(0), jnp.int32(0)), None, length=n_steps)
    return out

  return jax.jit(jax.vmap(one))


for run in sys.argv[2:]:
  algo, cfg, env_name, over, params, step = ev.load_run(run)
  pol = pilco.controller_params(pilco.restore_params(params))
  env = mjx_envs.make(env_name, init="swingup_noise")
  n = int(round(30.0 / env.dt))
  k_start, _ = jax.random.split(jax.random.PRNGKey(cfg.seed + 10_000))
  x0 = jax.vmap(env._init.sample)(jax.random.split(k_start, 100))
  res = []
  for m in sys.argv[1].split(","):
    mode, _, w = m.partition(":")
    fn = make_rollout(env, cfg, pol, mode, int(w or 0), n)
    out = jax.tree.map(np.asarray, fn(x0[:, :3], x0[:, 3:]))
    h = pilco.hold_result(env, out, 20.0)
    res.append(f"{m}: {100 * h['success_rate']:.0f}% rail {100 * h['rail_rate']:.0f}%")
  print(run.split("/")[3], cfg.seed, " | ".join(res), flush=True)
