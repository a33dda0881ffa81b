"""Closed loop: the walking controller walks on the filter's velocity estimate (issue item 5).

    python -m estimator.closed_loop [--episodes-per-setting 4] [--seconds 20] [--out DIR]

Each setting is a (filter parameters, sensor-noise scale) pair; all settings run as one vmapped
MJX batch (the filter's parameters and the noise scale are per-episode *state* of the velocity
source, so the whole sweep compiles once). Per episode: the distance walked before falling (or
in the full horizon) and the RMSE of the velocity the controller was given. Writes
``closed_loop.json`` and ``closed_loop.png`` (distance against velocity RMSE: the report's
"the smaller the error, the farther the robot goes" as a measured curve).

The filter step is :func:`estimator.filter.filter_step` on one sample; the sensors are MuJoCo's
(IMU quaternion, gyro, accelerometer, encoders, touch) with white noise of std
``noise_scale x (acc 0.1 m/s^2, gyro 0.005 rad/s, q 2e-4 rad, qd 0.02 rad/s, quat 0.002 rad)``.
The touch-down trust ramp is off here (the velocity source sees one sample at a time).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from estimator import filter as F
from mjx_envs.biped import model as bm
from mjx_envs.biped import walk_eval as W
from toolkit import rotations

BASE_NOISE = {"acc": 0.1, "gyro": 0.005, "q": 2e-4, "qd": 0.02, "quat": 0.002}


@dataclasses.dataclass(frozen=True)
class ClosedLoopConfig:
  """Walk the biped on the filter's velocity estimate for several noise settings."""

  episodes_per_setting: int = 4  # episodes of each setting (one batch for all)
  seconds: float = 20.0  # horizon
  seed: int = 0  # commands, starts and sensor noise
  noise_scales: str = "1,4,16"  # sensor-noise multipliers
  presets: str = "report,cheetah,cheetah+roll"  # filter parameter sets; "tuned=FILE" loads one
  vx: float = 0.5  # commanded forward speed, m/s
  out: str = "runs/closed_loop"


def _param_sets(spec: str):

  out = {}
  for item in spec.split(","):
    item = item.strip()
    if item.startswith("tuned="):
      with open(item[6:]) as fh:
        out["tuned"] = F.params_from_dict(json.load(fh))
    elif item.endswith("+roll"):
      out[item] = F.PRESETS[item[:-5]](roll_radius_m=0.03, ramp_s=0.0)
    else:
      out[item] = F.PRESETS[item](ramp_s=0.0)
  return out


def make_velocity_source():
  """``(vel_state, meas, d, key) -> (v_world, vel_state)`` running the filter on noisy sensors.

  vel_state: dict(params=FilterParams leaves, noise=scalar, x=(3,4), P=(3,4,4), init=bool).
  """
  import jax
  import jax.numpy as jnp

  ids = bm.ids(bm.load_model())
  a0, a1 = ids["imu_acc"]

  class _One:
    pass

  def source(vs, meas, d, key):
    k = jax.random.split(key, 5)
    s = vs["noise"]
    n = lambda kk, shape, sd: s * sd * jax.random.normal(kk, shape)
    dq = n(k[4], (3,), BASE_NOISE["quat"])
    quat = meas["quat"]
    quat = rotations.quat_mul(quat, jnp.concatenate([jnp.ones(1), 0.5 * dq]))  # small-angle noise
    b = _One()
    b.imu_quat = (quat / jnp.linalg.norm(quat))[None]
    b.gyro = (meas["gyro"] + n(k[0], (3,), BASE_NOISE["gyro"]))[None]
    b.acc = (d.sensordata[a0:a1] + n(k[1], (3,), BASE_NOISE["acc"]))[None]
    b.q = (meas["q"] + n(k[2], (6,), BASE_NOISE["q"]))[None]
    b.qd = (meas["qd"] + n(k[3], (6,), BASE_NOISE["qd"]))[None]
    b.contact = meas["contact"][None]
    b.contact_force = meas["contact"][None] * 100.0
    b.joint_fresh = jnp.ones((1,), bool)
    b.mask = jnp.ones((1,), bool)
    b.meta = {"dt_s": bm.PHYSICS_DT_S}
    p = vs["params"]
    inp = F.make_inputs(p, b)
    x0, P0 = F.initial_state(p, inp)
    x = jnp.where(vs["init"], vs["x"], x0)
    P = jnp.where(vs["init"], vs["P"], P0)
    row = F.StepInput(*jax.tree_util.tree_map(lambda a: a[0], tuple(inp._replace(dt_s=inp.dt_s[None]))))
    (x, P), _ = F.filter_step(p, (x, P), row)
    v = x[:, 1]
    return v, {**vs, "x": x, "P": P, "init": jnp.ones((), bool)}

  return source


def run(cfg: ClosedLoopConfig) -> dict:
  import jax
  import jax.numpy as jnp

  sets = _param_sets(cfg.presets)
  scales = [float(s) for s in cfg.noise_scales.split(",")]
  settings = [(name, s) for name in sets for s in scales]
  E = cfg.episodes_per_setting
  B = len(settings) * E
  ecfg = W.EvalConfig(
    episodes=B,
    seconds=cfg.seconds,
    seed=cfg.seed,
    vx_min=cfg.vx,
    vx_max=cfg.vx,
    push_min_n=0.0,
    push_max_n=0.0,
    video=False,
    progress=True,
  )
  ep = W.sample_episodes(ecfg)
  mx, d0 = W.initial_data(bm.load_model(), ep)
  plist = [sets[name].astype(jnp.float32) for name, _ in settings for _ in range(E)]
  params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *plist)
  vs0 = {
    "params": params,
    "noise": jnp.asarray([s for _, s in settings for _ in range(E)], jnp.float32),
    "x": jnp.zeros((B, 3, 4)),
    "P": jnp.zeros((B, 3, 4, 4)),
    "init": jnp.zeros((B,), bool),
  }
  n_steps = int(round(cfg.seconds / bm.PHYSICS_DT_S))
  t0 = time.time()
  tr = W.simulate(
    mx,
    d0,
    jnp.asarray(ep["command"]),
    n_steps,
    velocity_source=SOURCE,
    vel_state0=vs0,
    key=jax.random.PRNGKey(cfg.seed),
    progress=True,
    push_time_s=np.full(B, np.inf),
    push_force_n=np.zeros((B, 3)),
    record_every=10,
  )
  wall = time.time() - t0
  qpos = tr["qpos"]  # (T, B, 13)
  t_fall = tr["t_fall_s"]
  rec_t = tr["time"]
  R = rotations.quat_to_mat_np(qpos[..., 3:7])
  yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
  vh = tr["vel_heading"]
  v_true = np.stack(
    [
      np.cos(yaw) * vh[..., 0] - np.sin(yaw) * vh[..., 1],
      np.sin(yaw) * vh[..., 0] + np.cos(yaw) * vh[..., 1],
      vh[..., 2],
    ],
    -1,
  )
  rows = []
  for i in range(B):
    alive_t = rec_t <= t_fall[i] - 1e-9
    e = tr["vel_used"][alive_t, i] - v_true[alive_t, i]
    k_end = max(int(alive_t.sum()) - 1, 0)
    dist = float(np.linalg.norm(qpos[k_end, i, :2] - qpos[0, i, :2]))
    name, s = settings[i // E]
    rows.append(
      {
        "setting": name,
        "noise_scale": s,
        "episode": i,
        "fell": bool(not tr["alive"][i]),
        "t_fall_s": float(t_fall[i]),
        "distance_m": dist,
        "vel_rmse_mps": float(np.sqrt(np.mean(np.sum(e**2, -1)))),
      }
    )
  summary = []
  for name, s in settings:
    r = [x for x in rows if x["setting"] == name and x["noise_scale"] == s]
    summary.append(
      {
        "setting": name,
        "noise_scale": s,
        "vel_rmse_mps": float(np.mean([x["vel_rmse_mps"] for x in r])),
        "distance_m": float(np.mean([x["distance_m"] for x in r])),
        "falls": int(sum(x["fell"] for x in r)),
        "episodes": len(r),
      }
    )
  os.makedirs(cfg.out, exist_ok=True)
  res = {"config": dataclasses.asdict(cfg), "wall_s": wall, "summary": summary, "episodes": rows}
  with open(os.path.join(cfg.out, "closed_loop.json"), "w") as fh:
    json.dump(res, fh, indent=1)
  print(f"{'setting':<16}{'noise x':>8}{'|v| RMSE m/s':>14}{'distance m':>12}{'falls':>7}")
  for r in summary:
    print(
      f"{r['setting']:<16}{r['noise_scale']:>8g}{r['vel_rmse_mps']:>14.4f}{r['distance_m']:>12.2f}"
      f"{r['falls']:>4}/{r['episodes']}"
    )
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(6.5, 4.2))
  for name in sets:
    xs = [r["vel_rmse_mps"] for r in rows if r["setting"] == name]
    ys = [r["distance_m"] for r in rows if r["setting"] == name]
    ax.scatter(xs, ys, label=name, s=18)
  ax.set_xscale("log")
  ax.set_xlabel("velocity RMSE of the estimate the controller walked on (m/s)")
  ax.set_ylabel(f"distance walked in {cfg.seconds:g} s or before falling (m)")
  ax.legend()
  ax.grid(alpha=0.3)
  fig.tight_layout()
  fig.savefig(os.path.join(cfg.out, "closed_loop.png"), dpi=110)
  print(f"wrote {cfg.out}/closed_loop.json, closed_loop.png ({wall:.0f} s)")
  return res


SOURCE = None


def main(argv: Sequence[str] | None = None) -> int:
  global SOURCE
  p = argparse.ArgumentParser(prog="python -m estimator.closed_loop", description=__doc__.split("\n\n")[0])
  for f in dataclasses.fields(ClosedLoopConfig):
    typ = {"episodes_per_setting": int, "seed": int, "seconds": float, "vx": float}.get(f.name, str)
    p.add_argument("--" + f.name.replace("_", "-"), type=typ, default=f.default)
  cfg = ClosedLoopConfig(**vars(p.parse_args(argv)))
  SOURCE = make_velocity_source()
  run(cfg)
  return 0


if __name__ == "__main__":
  sys.exit(main())
