"""Record walking datasets: every episode in one vmapped MJX batch, streamed to HDF5.

    python -m mjx_envs.biped.record --episodes 256 --seconds 20 --out data/biped_walk.h5

Each episode draws a command (forward speed, optional lateral speed and yaw
rate), a floor friction, a perturbed initial state and one push; the walking
controller (:mod:`mjx_envs.biped.controller`) runs on the sensors it would
have on the robot (noisy IMU, encoders, contact flags, with one physics step
of latency) and on the true body velocity (``--velocity truth``). The batch
is advanced in chunks of ``--chunk-seconds`` by a jitted ``lax.scan`` of
``vmap(step)``; each chunk is copied to the host and appended to the file,
so memory stays bounded by one chunk. An episode whose robot falls (base
below 0.35 m or tilted past 45°) is cut at the fall.

Timing convention (see DATASET.md): row k holds the state at t_k = k·dt —
joint positions/velocities and truth — and the sensors computed from that
state (MuJoCo evaluates sensors before integrating, so the IMU's specific
force at t_k is the acceleration that takes v_k to v_{k+1}).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from mjx_envs._mjx import mjx
from mjx_envs.biped import model as bm
from mjx_envs.biped import sensors
from toolkit import dataset

FALL_HEIGHT_M = 0.35
FALL_TILT_RAD = math.radians(45.0)


def _f(default, help_, **kw):
  return dataclasses.field(default=default, metadata={"help": help_, **kw})


@dataclasses.dataclass(frozen=True)
class RecordConfig:
  episodes: int = _f(256, "number of trajectories (one vmapped batch)")
  seconds: float = _f(20.0, "length of each trajectory before any fall, s")
  seed: int = _f(0, "seed of commands, frictions, pushes, starts and sensor noise")
  out: str = _f("data/biped_walk.h5", "output HDF5 file (written atomically)")
  vx_min: float = _f(0.2, "lowest commanded forward speed, m/s")
  vx_max: float = _f(1.0, "highest commanded forward speed, m/s")
  vy_max: float = _f(0.0, "commanded lateral speed drawn from U(-vy_max, vy_max), m/s")
  yaw_rate_max: float = _f(0.0, "commanded yaw rate drawn from U(-max, max), rad/s")
  friction_min: float = _f(0.4, "lowest floor friction coefficient")
  friction_max: float = _f(1.0, "highest floor friction coefficient")
  push_min_n: float = _f(10.0, "smallest horizontal push on the base, N")
  push_max_n: float = _f(30.0, "largest horizontal push on the base, N")
  push_seconds: float = _f(0.1, "push duration, s (one push per episode, at a random time)")
  init_noise: float = _f(0.02, "scale of the initial-state perturbation (rad for joints, m/s for velocity)")
  noise_scale: float = _f(1.0, "multiplies every sensor-noise figure (0 = clean sensors)")
  controller_sensors: str = _f("noisy", "what the controller reads: 'noisy' (as recorded) or 'clean'")
  joint_rate_hz: float = _f(1000.0, "joint/contact stream rate, Hz (must divide the 1000 Hz physics rate)")
  chunk_seconds: float = _f(5.0, "simulated seconds per jitted chunk (bounds host memory: ~0.9 MB per episode-second)")
  compression: str = _f("gzip", "HDF5 compression: 'gzip' or 'none'")

  def validate(self) -> RecordConfig:
    def need(cond, name, what):
      if not cond:
        raise ValueError(f"{name}={getattr(self, name)!r}: expected {what}")

    need(isinstance(self.episodes, int) and self.episodes >= 1, "episodes", "an integer >= 1")
    need(self.seconds > 0, "seconds", "> 0")
    need(0 <= self.vx_min <= self.vx_max, "vx_min", "0 <= vx_min <= vx_max")
    need(self.vy_max >= 0, "vy_max", ">= 0")
    need(self.yaw_rate_max >= 0, "yaw_rate_max", ">= 0")
    need(0 < self.friction_min <= self.friction_max <= 5, "friction_min", "0 < friction_min <= friction_max <= 5")
    need(0 <= self.push_min_n <= self.push_max_n, "push_min_n", "0 <= push_min_n <= push_max_n")
    need(self.push_seconds >= 0, "push_seconds", ">= 0")
    need(self.init_noise >= 0, "init_noise", ">= 0")
    need(self.noise_scale >= 0, "noise_scale", ">= 0")
    need(self.controller_sensors in ("noisy", "clean"), "controller_sensors", "'noisy' or 'clean'")
    k = 1.0 / (bm.PHYSICS_DT_S * self.joint_rate_hz) if self.joint_rate_hz > 0 else 0.0
    need(
      self.joint_rate_hz > 0 and abs(k - round(k)) < 1e-9 and round(k) >= 1,
      "joint_rate_hz",
      "a rate that divides 1000 Hz (1000, 500, 250, 200, 100, ...)",
    )
    need(self.chunk_seconds > 0, "chunk_seconds", "> 0")
    need(self.compression in ("gzip", "none"), "compression", "'gzip' or 'none'")
    return self

  @property
  def joint_every(self) -> int:
    return int(round(1.0 / (bm.PHYSICS_DT_S * self.joint_rate_hz)))


def sample_episodes(cfg: RecordConfig, key: jax.Array) -> dict[str, jax.Array]:
  """Per-episode randomisation (all arrays with a leading episode axis)."""
  n = cfg.episodes
  ks = jax.random.split(key, 10)
  u = lambda k, lo, hi, shape=(n,): jax.random.uniform(k, shape, minval=lo, maxval=hi)
  ang = u(ks[5], -math.pi, math.pi)
  mag = u(ks[6], cfg.push_min_n, cfg.push_max_n)
  return {
    "command": jp.stack(
      [
        u(ks[0], cfg.vx_min, cfg.vx_max),
        u(ks[1], -cfg.vy_max, cfg.vy_max),
        u(ks[2], -cfg.yaw_rate_max, cfg.yaw_rate_max),
      ],
      axis=-1,
    ),
    "friction": u(ks[3], cfg.friction_min, cfg.friction_max),
    # one push in the episode's middle 80 %, and not in the first second (gait start-up)
    "push_time_s": u(ks[4], min(max(1.0, 0.1 * cfg.seconds), 0.9 * cfg.seconds), 0.9 * cfg.seconds),
    "push_force_n": jp.stack([mag * jp.cos(ang), mag * jp.sin(ang), jp.zeros(n)], axis=-1),
    "qpos_noise": cfg.init_noise * jax.random.normal(ks[7], (n, 6)),
    "qvel_noise": cfg.init_noise * jax.random.normal(ks[8], (n, 6)),
    "noise_key": jax.random.split(ks[9], n),
  }


def fallen(qpos: jax.Array) -> jax.Array:
  w, x, y, z = qpos[..., 3], qpos[..., 4], qpos[..., 5], qpos[..., 6]
  up_z = 1.0 - 2.0 * (x * x + y * y)  # world z of the body z axis
  return (qpos[..., 2] < FALL_HEIGHT_M) | (up_z < math.cos(FALL_TILT_RAD))


class Recorder:
  """Builds the batched, chunked rollout once; :meth:`run` streams it to a file."""

  def __init__(self, cfg: RecordConfig, controller=None, walker_cfg=None):
    self.cfg = cfg.validate()
    if controller is None:
      from mjx_envs.biped import controller as controller_mod

      controller = controller_mod
    self.ctl = controller
    self.wcfg = walker_cfg if walker_cfg is not None else controller.WalkerConfig()
    self.noise = sensors.NoiseConfig().scaled(cfg.noise_scale).validate()
    self.mj_model = bm.load_model()
    self.mx = mjx.put_model(self.mj_model)
    self.chunk = max(1, int(round(cfg.chunk_seconds / bm.PHYSICS_DT_S)))
    self.n_steps = int(round(cfg.seconds / bm.PHYSICS_DT_S))
    self._chunk_fn = jax.jit(self._make_chunk())
    self._init_fn = jax.jit(self._make_init())

  # -- pure pieces ----------------------------------------------------------------
  def _meas(self, row):
    return {
      "quat": row["quat"],
      "gyro": row["gyro"],
      "q": row["q"],
      "qd": row["qd"],
      "contact": row["contact"],
      "time": row["time"],
    }

  def _initial_data(self, ep_np):
    """Batched MJX data of the perturbed starts, built with native MuJoCo.

    ``mj_forward`` per episode on the host costs microseconds, where a jitted
    ``vmap(mjx.forward)`` would cost a second full compile of the pipeline and
    ``mjx.put_data`` per episode ~80 ms. Only the state and the quantities the
    first readout uses are per episode; ``mjx.step`` recomputes the rest.
    """
    import mujoco

    m = bm.load_model()
    n = self.cfg.episodes
    qpos, qvel = np.zeros((n, m.nq)), np.zeros((n, m.nv))
    sens, sites = np.zeros((n, m.nsensordata)), np.zeros((n, m.nsite, 3))
    d = mujoco.MjData(m)
    for i in range(n):
      m.geom_friction[:, 0] = ep_np["friction"][i]
      mujoco.mj_resetData(m, d)
      d.qpos[:] = bm.stand_qpos()
      d.qpos[7:] += ep_np["qpos_noise"][i]
      d.qvel[6:] = ep_np["qvel_noise"][i]
      mujoco.mj_forward(m, d)
      qpos[i], qvel[i], sens[i], sites[i] = d.qpos, d.qvel, d.sensordata, d.site_xpos
    d0 = mjx.put_data(m, d)
    batched = jax.tree_util.tree_map(lambda x: jp.broadcast_to(x, (n,) + x.shape), d0)
    f32 = d0.qpos.dtype
    return batched.replace(
      qpos=jp.asarray(qpos, f32),
      qvel=jp.asarray(qvel, f32),
      sensordata=jp.asarray(sens, f32),
      site_xpos=jp.asarray(sites, f32),
    )

  def _make_init(self):
    mx, ctl, wcfg, noise = self.mx, self.ctl, self.wcfg, self.noise

    def init_one(d, nkey):
      clean = sensors.readout(mx, d)
      ns = sensors.init_noise(noise, jax.random.fold_in(nkey, 0))
      row, ns = sensors.corrupt(noise, ns, clean, jax.random.fold_in(nkey, 1))
      row = {
        **row,
        "time": jp.zeros(()),
        "clean_contact": (clean["force"] > noise.contact_threshold_n).astype(jp.float32),
      }
      return {
        "d": d,
        "cs": ctl.init_state(wcfg),
        "ns": ns,
        "row": row,
        "alive": jp.ones((), bool),
        "n": jp.zeros((), jp.int32),
      }

    def init(d, ep):
      return jax.vmap(init_one)(d, ep["noise_key"])

    return init

  def _make_chunk(self):
    cfg, mx, ctl, wcfg, noise = self.cfg, self.mx, self.ctl, self.wcfg, self.noise
    dt = bm.PHYSICS_DT_S
    clean_ctl = cfg.controller_sensors == "clean"

    def step_one(carry, k, friction, command, push_t, push_f, nkey):
      m = mx.replace(geom_friction=mx.geom_friction.at[:, 0].set(friction))
      d, cs, ns, prev = carry["d"], carry["cs"], carry["ns"], carry["row"]
      t = k.astype(jp.float32) * dt
      meas = self._meas(prev)
      if clean_ctl:
        meas = {**meas, "contact": prev["clean_contact"]}
      tau, cs = ctl.control(wcfg, cs, meas, prev["base_vel"], command)
      on = (t >= push_t) & (t < push_t + cfg.push_seconds)
      xfrc = d.xfrc_applied.at[1, 0:3].set(jp.where(on, push_f, 0.0))
      d2 = mjx.step(m, d.replace(ctrl=tau, xfrc_applied=xfrc))
      # row k: state of d (time t) and the sensors MuJoCo computed from it (in d2)
      clean = sensors.readout(m, d2)
      clean = {
        **clean,
        "q": d.qpos[7:13],
        "qd": d.qvel[6:12],
        "base_pos": d.qpos[0:3],
        "base_vel": d.qvel[0:3],
        "base_quat": d.qpos[3:7],
      }
      row, ns = sensors.corrupt(noise, ns, clean, jax.random.fold_in(nkey, k + 2))
      if clean_ctl:
        row_ctl = {**row, **{key: clean[key] for key in ("quat", "gyro", "q", "qd")}}
      else:
        row_ctl = row
      row_ctl = {
        **row_ctl,
        "time": t + dt,
        "clean_contact": (clean["force"] > noise.contact_threshold_n).astype(jp.float32),
      }
      alive = carry["alive"] & ~fallen(d.qpos)
      n = carry["n"] + alive.astype(jp.int32)
      out = {
        "time": t,
        "imu/quat": row["quat"],
        "imu/gyro": row["gyro"],
        "imu/acc": row["acc"],
        "joints/q": row["q"],
        "joints/qd": row["qd"],
        "contact/flag": row["contact"],
        "contact/force": row["force"],
        "truth/base_pos": clean["base_pos"],
        "truth/base_vel": clean["base_vel"],
        "truth/base_quat": clean["base_quat"],
        "truth/foot_pos": clean["foot_pos"],
      }
      new = {"d": d2, "cs": cs, "ns": ns, "row": row_ctl, "alive": alive, "n": n}
      return new, out

    def chunk(carry, k0, ep):
      def body(c, k):
        return jax.vmap(step_one, in_axes=(0, None, 0, 0, 0, 0, 0))(
          c, k, ep["friction"], ep["command"], ep["push_time_s"], ep["push_force_n"], ep["noise_key"]
        )

      ks = k0 + jp.arange(self.chunk, dtype=jp.int32)
      carry, out = jax.lax.scan(body, carry, ks)
      return carry, jax.tree_util.tree_map(lambda a: jp.swapaxes(a, 0, 1), out)

    return chunk

  # -- impure driver --------------------------------------------------------------
  def run(self, progress: bool = True) -> dict[str, Any]:
    import json

    cfg = self.cfg
    ep = sample_episodes(cfg, jax.random.PRNGKey(cfg.seed))
    ep_np = jax.tree_util.tree_map(np.asarray, ep)
    attrs = {
      "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
      "model_hash": bm.model_hash(),
      "model_xml": open(bm.ASSET).read(),
      "dt_s": bm.PHYSICS_DT_S,
      "imu_rate_hz": 1.0 / bm.PHYSICS_DT_S,
      "joint_rate_hz": cfg.joint_rate_hz,
      "joint_names": list(bm.JOINTS),
      "foot_names": ["left", "right"],
      "foot_radius_m": bm.FOOT_RADIUS_M,
      "controller": getattr(self.ctl, "__name__", str(self.ctl)),
      "controller_config": json.dumps(dataclasses.asdict(self.wcfg), sort_keys=True, default=str),
      "noise": json.dumps(dataclasses.asdict(self.noise), sort_keys=True),
      "record_config": json.dumps(dataclasses.asdict(cfg), sort_keys=True),
      "seed": cfg.seed,
      "source": "simulation",
    }
    names = [f"traj_{i:04d}" for i in range(cfg.episodes)]
    t0 = time.perf_counter()
    carry = self._init_fn(self._initial_data(ep_np), ep)
    bar = None
    if progress:
      from tqdm.auto import tqdm

      bar = tqdm(
        total=self.n_steps * cfg.episodes,
        unit="step",
        unit_scale=True,
        desc=f"recording {cfg.episodes} × {cfg.seconds:g} s",
        dynamic_ncols=True,
      )
    comp = None if cfg.compression == "none" else cfg.compression
    je = cfg.joint_every
    compile_s = None
    with dataset.Writer(cfg.out, attrs, compression=comp) as w:
      for i, name in enumerate(names):
        w.create(
          name,
          {
            "episode": i,
            "command": ep_np["command"][i].tolist(),
            "friction": float(ep_np["friction"][i]),
            "push_time_s": float(ep_np["push_time_s"][i]),
            "push_force_n": ep_np["push_force_n"][i].tolist(),
            "push_seconds": cfg.push_seconds,
          },
        )
      k0 = 0
      while k0 < self.n_steps:
        tc = time.perf_counter()
        carry, out = self._chunk_fn(carry, jp.int32(k0), ep)
        out = jax.tree_util.tree_map(np.asarray, out)
        if compile_s is None:
          compile_s = time.perf_counter() - tc
        n_here = min(self.chunk, self.n_steps - k0)
        for i, name in enumerate(names):
          rows = {p: a[i, :n_here] for p, a in out.items()}
          sel = (np.arange(k0, k0 + n_here) % je) == 0
          for p, c in dataset.CHANNEL_BY_PATH.items():
            if c.stream == "joint" and p != "joints/time":
              rows[p] = rows[p][sel]
          rows["joints/time"] = rows["time"][sel]
          w.append(name, rows)
        k0 += n_here
        if bar is not None:
          bar.update(n_here * cfg.episodes)
      n_alive = np.asarray(carry["n"])
      alive = np.asarray(carry["alive"])
      for i, name in enumerate(names):
        n = max(1, min(int(n_alive[i]), self.n_steps))
        nj = int(math.ceil(n / je))
        w.truncate(name, n, nj)
        w.set_attrs(
          name, {"fell": bool(not alive[i]), "fall_time_s": None if alive[i] else n * bm.PHYSICS_DT_S, "n_steps": n}
        )
      wall = time.perf_counter() - t0
      w.set_attrs(None, {"wall_s": wall})
    if bar is not None:
      bar.close()
    sim_steps = self.n_steps * cfg.episodes
    return {
      "path": cfg.out,
      "episodes": cfg.episodes,
      "fell": int((~alive).sum()),
      "wall_s": wall,
      "first_chunk_s": compile_s,
      "sim_steps": sim_steps,
      "sim_steps_per_s": sim_steps / wall,
    }


def main(argv: Sequence[str] | None = None) -> int:
  from toolkit import cli

  try:
    cfg = cli.parse(
      RecordConfig, RecordConfig(), argv, prog="python -m mjx_envs.biped.record", description=__doc__.split("\n\n")[0]
    ).validate()
  except ValueError as e:
    print(f"python -m mjx_envs.biped.record: error: {e}", file=sys.stderr)
    return 2
  res = Recorder(cfg).run()
  print(
    f"wrote {res['path']}: {res['episodes']} trajectories, {res['fell']} fell; "
    f"{res['sim_steps']:,} sim steps in {res['wall_s']:.1f} s "
    f"({res['sim_steps_per_s']:,.0f} steps/s incl. compile ≈{res['first_chunk_s']:.0f} s)"
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
