"""Record walking datasets: every episode in one vmapped MJX batch, streamed to HDF5.

    python -m mjx_envs.biped.record --episodes 256 --seconds 20 --out data/biped_walk.h5

Each episode draws a command (forward speed, optional lateral speed and yaw
rate), a floor friction, a perturbed initial state and one push; the walking
controller (:mod:`mjx_envs.biped.controller`) runs on the sensors it would
have on the robot (noisy IMU, encoders, contact flags, with one physics step
of latency) and on the true body velocity. The episodes are those
:func:`mjx_envs.biped.rollout.sample_episodes` draws (``walk_eval`` draws the
same ones from the same seed). The batch is advanced in chunks of
``--chunk-seconds`` by a jitted ``lax.scan`` of ``vmap(step)``; each chunk is
copied to the host and appended to the file, so memory stays bounded by one
chunk. An episode whose robot falls (:func:`mjx_envs.biped.rollout.fallen`:
base below 0.35 m or tilted past 45°) is cut at the fall.

Timing convention (see DATASET.md): row k holds the state at t_k = k·dt —
joint positions/velocities and truth — and the sensors computed from that
state (MuJoCo evaluates sensors before integrating, so the IMU's specific
force at t_k is the acceleration that takes v_k to v_{k+1}).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from mjx_envs._mjx import mjx
from mjx_envs.biped import controller as default_controller
from mjx_envs.biped import model as bm
from mjx_envs.biped import rollout, sensors
from toolkit import cli, dataset


@dataclasses.dataclass(frozen=True)
class RecordConfig(rollout.EpisodeConfig):
  """The recording: the episodes (fields of :class:`~mjx_envs.biped.rollout.EpisodeConfig`), the start's
  perturbation, the sensors and the file."""

  seed: int = rollout.field(0, "seed of commands, frictions, pushes, starts and sensor noise")
  chunk_seconds: float = rollout.field(
    5.0, "simulated seconds per jitted chunk (bounds host memory: ~0.9 MB per episode-second)"
  )
  out: str = rollout.field("data/biped_walk.h5", "output HDF5 file (written atomically)")
  init_noise: float = rollout.field(
    0.02, "σ of the initial-state perturbation (rad for joint angles, m/s and rad/s for base and joint velocities)"
  )
  noise_scale: float = rollout.field(1.0, "multiplies every sensor-noise figure (0 = clean sensors)")
  controller_sensors: str = rollout.field("noisy", "what the controller reads: 'noisy' (as recorded) or 'clean'")
  joint_rate_hz: float = rollout.field(1000.0, "joint/contact stream rate, Hz (must divide the 1000 Hz physics rate)")
  compression: str = rollout.field("gzip", "HDF5 compression: 'gzip' or 'none'")

  def validate(self) -> RecordConfig:
    super().validate()
    need = self._need
    need(self.init_noise >= 0, "init_noise", ">= 0")
    need(self.noise_scale >= 0, "noise_scale", ">= 0")
    need(self.controller_sensors in ("noisy", "clean"), "controller_sensors", "'noisy' or 'clean'")
    k = 1.0 / (bm.PHYSICS_DT_S * self.joint_rate_hz) if self.joint_rate_hz > 0 else 0.0
    need(
      self.joint_rate_hz > 0 and abs(k - round(k)) < 1e-9 and round(k) >= 1,
      "joint_rate_hz",
      "a rate that divides 1000 Hz (1000, 500, 250, 200, 100, ...)",
    )
    need(self.compression in ("gzip", "none"), "compression", "'gzip' or 'none'")
    return self

  def init_sigmas(self) -> tuple[float, float, float]:
    return (self.init_noise, self.init_noise, 0.0)

  @property
  def joint_every(self) -> int:
    return int(round(1.0 / (bm.PHYSICS_DT_S * self.joint_rate_hz)))


def sample_episodes(cfg: RecordConfig) -> dict[str, np.ndarray]:
  """:func:`mjx_envs.biped.rollout.sample_episodes` plus each episode's sensor-noise key (``noise_key``)."""
  ep = rollout.sample_episodes(cfg)
  ep["noise_key"] = np.asarray(jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.episodes))
  return ep


fallen = rollout.fallen


class Recorder:
  """Builds the batched, chunked rollout once; :meth:`run` streams it to a file."""

  def __init__(self, cfg: RecordConfig, controller=None, walker_cfg=None):
    self.cfg = cfg.validate()
    if controller is None:
      controller = default_controller
    self.ctl = controller
    self.wcfg = walker_cfg if walker_cfg is not None else controller.WalkerConfig()
    self.noise = sensors.NoiseConfig().scaled(cfg.noise_scale).validate()
    self.mj_model = bm.load_model()
    self.mx = mjx.put_model(self.mj_model)
    self.chunk = cfg.chunk_steps
    self.n_steps = cfg.n_steps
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

    def chunk(carry, k0, ep):  # -> (carry, out (B, chunk, ...))
      def body(c, k):
        return jax.vmap(step_one, in_axes=(0, None, 0, 0, 0, 0, 0))(
          c, k, ep["friction"], ep["command"], ep["push_time_s"], ep["push_force_n"], ep["noise_key"]
        )

      carry, out = rollout.scan_chunk(body, carry, k0, self.chunk)
      return carry, jax.tree_util.tree_map(lambda a: jp.swapaxes(a, 0, 1), out)

    return chunk

  # -- impure driver --------------------------------------------------------------
  def run(self, progress: bool = True) -> dict[str, Any]:
    cfg = self.cfg
    ep_np = sample_episodes(cfg)
    ep = {k: jp.asarray(ep_np[k], jp.float32) for k in ("command", "friction", "push_time_s", "push_force_n")}
    ep["noise_key"] = jp.asarray(ep_np["noise_key"])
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
    _, d0 = rollout.initial_data(self.mj_model, ep_np)
    carry = self._init_fn(d0, ep)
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
      chunk_fn = lambda c, k0: self._chunk_fn(c, k0, ep)
      tc = time.perf_counter()
      chunks = rollout.run_chunks(chunk_fn, carry, self.n_steps, self.chunk)
      for k0, n_here, carry, out in chunks:  # noqa: B007  (the last chunk's carry is read below)
        if compile_s is None:
          compile_s = time.perf_counter() - tc
        for i, name in enumerate(names):
          rows = {p: a[i, :n_here] for p, a in out.items()}
          sel = (np.arange(k0, k0 + n_here) % je) == 0
          for p, c in dataset.CHANNEL_BY_PATH.items():
            if c.stream == "joint" and p != "joints/time":
              rows[p] = rows[p][sel]
          rows["joints/time"] = rows["time"][sel]
          w.append(name, rows)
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
