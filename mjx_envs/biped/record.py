"""Record walking datasets: a batch of randomised walking episodes, streamed to HDF5.

    python -m mjx_envs.biped.record --episodes 256 --seconds 20 --out data/biped_walk.h5
    python -m mjx_envs.biped.record --backend mjx ...      # the same file from MJX

Each episode draws a command (forward speed, optional lateral speed and yaw
rate), a floor friction, a perturbed initial state and one push; the walking
controller (:mod:`mjx_envs.biped.controller`) runs on the sensors it would
have on the robot (noisy IMU, encoders, contact flags, with one physics step
of latency) and on the true body velocity. The episodes are those
:func:`mjx_envs.biped.rollout.sample_episodes` draws (``walk_eval`` draws the
same ones from the same seed). An episode whose robot falls
(:func:`mjx_envs.biped.rollout.fallen`: base below 0.35 m or tilted past 45°)
is cut at the fall.

Two physics backends, one schema: ``--backend mujoco`` (default) steps native
MuJoCo, one ``mujoco.rollout`` call over the batch per physics step on
``--threads`` threads (:mod:`mjx_envs.biped.native`), with the controller and
the sensor model as one jitted JAX call in between; ``--backend mjx`` runs the
same controller and sensor model inside a jitted ``lax.scan`` of
``vmap(mjx.step)``. Either way the batch advances in chunks of
``--chunk-seconds``; each chunk is copied to the host and appended to the
file, so memory stays bounded by one chunk. The two backends' files are
close, not equal (float32 MJX against float64 MuJoCo; the base positions a
median 2.6 cm apart after 20 s): docs/biped/recording_backends.md.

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
import mujoco
import numpy as np

from mjx_envs._mjx import mjx
from mjx_envs.biped import controller as default_controller
from mjx_envs.biped import model as bm
from mjx_envs.biped import native, rollout, sensors
from toolkit import cli, dataset

BACKENDS = ("mujoco", "mjx")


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
  backend: str = rollout.field(
    "mujoco",
    "physics: 'mujoco' (native MuJoCo, mujoco.rollout over the batch, one call per physics step) or 'mjx' "
    "(jit + vmap + lax.scan of mjx.step); both run the same jitted controller and sensor model",
  )
  threads: int = rollout.field(0, "threads of the 'mujoco' backend (0 = every core)")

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
    need(self.backend in BACKENDS, "backend", "one of " + ", ".join(repr(b) for b in BACKENDS))
    need(isinstance(self.threads, int) and self.threads >= 0, "threads", "an integer >= 0 (0 = every core)")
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
  """Builds the batched rollout of the config's backend once; :meth:`run` streams it to a file.

  Both backends run the same jitted controller and sensor model (:meth:`_control`,
  :meth:`_observe`): inside one ``lax.scan`` with ``mjx.step`` (``mjx``), or once per physics
  step between ``mujoco.rollout`` calls of :class:`~mjx_envs.biped.native.NativeBatch` (``mujoco``).
  """

  def __init__(self, cfg: RecordConfig, controller=None, walker_cfg=None):
    self.cfg = cfg.validate()
    if controller is None:
      controller = default_controller
    self.ctl = controller
    self.wcfg = walker_cfg if walker_cfg is not None else controller.WalkerConfig()
    self.noise = sensors.NoiseConfig().scaled(cfg.noise_scale).validate()
    self.mj_model = bm.load_model()
    self.base_body = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "base")
    self.chunk = cfg.chunk_steps
    self.n_steps = cfg.n_steps
    if cfg.backend == "mjx":
      self.mx = mjx.put_model(self.mj_model)
      self._chunk_fn = jax.jit(self._make_chunk())
      self._init_fn = jax.jit(self._make_init())
    else:
      self._layout = self._out_layout()
      self._native_init_fn = jax.jit(self._make_native_init())
      self._native_step_fn = jax.jit(self._make_native_step())

  # -- pure pieces (one episode; vmapped by each backend) ----------------------------
  def _meas(self, row):
    return {
      "quat": row["quat"],
      "gyro": row["gyro"],
      "q": row["q"],
      "qd": row["qd"],
      "contact": row["contact"],
      "time": row["time"],
    }

  def _start(self, clean, nkey):
    """The carry before step 0: the controller's initial state and the sensors of the start."""
    noise = self.noise
    ns = sensors.init_noise(noise, jax.random.fold_in(nkey, 0))
    row, ns = sensors.corrupt(noise, ns, clean, jax.random.fold_in(nkey, 1))
    row = {
      **row,
      "time": jp.zeros(()),
      "clean_contact": (clean["force"] > noise.contact_threshold_n).astype(jp.float32),
    }
    return {
      "cs": self.ctl.init_state(self.wcfg),
      "ns": ns,
      "row": row,
      "alive": jp.ones((), bool),
      "n": jp.zeros((), jp.int32),
    }

  def _control(self, carry, command):
    """Torques of step k and the controller's new state, from the row of step k − 1 (one
    physics step of sensor latency)."""
    prev = carry["row"]
    meas = self._meas(prev)
    if self.cfg.controller_sensors == "clean":
      meas = {**meas, "contact": prev["clean_contact"]}
    return self.ctl.control(self.wcfg, carry["cs"], meas, prev["base_vel"], command)

  def _push(self, k, push_t, push_f):
    """The horizontal push (3,) on the base during step ``k``, N (world frame)."""
    t = k.astype(jp.float32) * bm.PHYSICS_DT_S
    on = (t >= push_t) & (t < push_t + self.cfg.push_seconds)
    return jp.where(on, push_f, 0.0)

  def _observe(self, carry, cs, k, qpos, qvel, clean, nkey):
    """Row ``k`` and the carry after step ``k``: ``qpos``/``qvel`` are the state at t_k, ``clean``
    (:func:`~mjx_envs.biped.sensors.readout`) the sensors MuJoCo computed from it during the step,
    ``cs`` the controller's state after its call at step ``k``."""
    cfg, noise = self.cfg, self.noise
    dt = bm.PHYSICS_DT_S
    t = k.astype(jp.float32) * dt
    clean = {
      **clean,
      "q": qpos[7:13],
      "qd": qvel[6:12],
      "base_pos": qpos[0:3],
      "base_vel": qvel[0:3],
      "base_quat": qpos[3:7],
    }
    row, ns = sensors.corrupt(noise, carry["ns"], clean, jax.random.fold_in(nkey, k + 2))
    if cfg.controller_sensors == "clean":
      row_ctl = {**row, **{key: clean[key] for key in ("quat", "gyro", "q", "qd")}}
    else:
      row_ctl = row
    row_ctl = {
      **row_ctl,
      "time": t + dt,
      "clean_contact": (clean["force"] > noise.contact_threshold_n).astype(jp.float32),
    }
    alive = carry["alive"] & ~fallen(qpos)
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
    return {"cs": cs, "ns": ns, "row": row_ctl, "alive": alive, "n": n}, out

  # -- backend "mjx": vmap + lax.scan of mjx.step ---------------------------------------
  def _make_init(self):
    mx = self.mx

    def init(d, ep):
      return jax.vmap(lambda d, nkey: {**self._start(sensors.readout(mx, d), nkey), "d": d})(d, ep["noise_key"])

    return init

  def _make_chunk(self):
    mx, base = self.mx, self.base_body

    def step_one(carry, k, friction, command, push_t, push_f, nkey):
      m = mx.replace(geom_friction=mx.geom_friction.at[:, 0].set(friction))
      d = carry["d"]
      tau, cs = self._control(carry, command)
      xfrc = d.xfrc_applied.at[base, 0:3].set(self._push(k, push_t, push_f))
      d2 = mjx.step(m, d.replace(ctrl=tau, xfrc_applied=xfrc))
      # row k: state of d (time t_k) and the sensors MuJoCo computed from it (in d2)
      new, out = self._observe(carry, cs, k, d.qpos, d.qvel, sensors.readout(m, d2), nkey)
      return {**new, "d": d2}, out

    def chunk(carry, k0, ep):  # -> (carry, out (B, chunk, ...))
      def body(c, k):
        return jax.vmap(step_one, in_axes=(0, None, 0, 0, 0, 0, 0))(
          c, k, ep["friction"], ep["command"], ep["push_time_s"], ep["push_force_n"], ep["noise_key"]
        )

      carry, out = rollout.scan_chunk(body, carry, k0, self.chunk)
      return carry, jax.tree_util.tree_map(lambda a: jp.swapaxes(a, 0, 1), out)

    return chunk

  def _mjx_chunks(self, ep_np, ep):
    _, d0 = rollout.initial_data(self.mj_model, ep_np)
    chunk_fn = lambda c, k0: self._chunk_fn(c, k0, ep)
    yield from rollout.run_chunks(chunk_fn, self._init_fn(d0, ep), self.n_steps, self.chunk)

  # -- backend "mujoco": native physics, the jitted controller and sensors in between -----
  # One jitted call per physics step maps (carry, state x_k, sensors of step k) to (carry, row k,
  # the torques and push of step k + 1), packed into one float32 array per episode:
  # [tau (nu), push (3), row k (the fields of _out_layout, flattened)].
  def _out_layout(self):
    """(name, shape) of each row field, in the packed order."""
    m = self.mj_model

    def row():
      frame = native.Frame(jp.zeros(m.nq), jp.zeros(m.nv), jp.zeros(m.nsensordata), jp.zeros((m.nsite, 3)))
      clean, key = sensors.readout(None, frame), jax.random.PRNGKey(0)
      carry = self._start(clean, key)
      return self._observe(carry, carry["cs"], jp.int32(0), frame.qpos, frame.qvel, clean, key)[1]

    return [(name, tuple(a.shape)) for name, a in jax.eval_shape(row).items()]

  def _make_native_init(self):
    def one(clean, command, push_t, push_f, nkey):
      carry = self._start(clean, nkey)
      tau, cs = self._control(carry, command)
      head = jp.concatenate([tau, self._push(jp.int32(0), push_t, push_f)])
      return {**carry, "cs": cs}, head

    def init(frame, ep):
      clean = jax.vmap(lambda f: sensors.readout(None, f))(frame)
      return jax.vmap(one)(clean, ep["command"], ep["push_time_s"], ep["push_force_n"], ep["noise_key"])

    return init

  def _make_native_step(self):
    m = self.mj_model
    fk = native.site_positions(m)
    nq, nv = m.nq, m.nv

    def one(carry, k, x, sens, command, push_t, push_f, nkey):
      qpos, qvel = x[:nq], x[nq : nq + nv]
      frame = native.Frame(qpos=qpos, qvel=qvel, sensordata=sens, site_xpos=fk(qpos))
      new, out = self._observe(carry, carry["cs"], k, qpos, qvel, sensors.readout(None, frame), nkey)
      tau, cs = self._control(new, command)
      push = self._push(k + 1, push_t, push_f)
      packed = jp.concatenate([tau, push] + [jp.reshape(out[name], (-1,)) for name, _ in self._layout])
      return {**new, "cs": cs}, packed

    def step(carry, k, x, sens, ep):
      return jax.vmap(one, in_axes=(0, None, 0, 0, 0, 0, 0, 0))(
        carry, k, x, sens, ep["command"], ep["push_time_s"], ep["push_force_n"], ep["noise_key"]
      )

    return step

  def _native_chunks(self, ep_np, ep):
    m, cfg = self.mj_model, self.cfg
    s0 = rollout.initial_states(m, ep_np)
    f32 = np.float32
    frame0 = native.Frame(*(jp.asarray(s0[k], f32) for k in native.Frame._fields))
    carry, head = self._native_init_fn(frame0, ep)
    head = np.asarray(head)
    layout = self._layout
    sizes = [int(np.prod(shape)) for _, shape in layout]
    nu = m.nu
    x = np.empty((cfg.episodes, m.nq + m.nv), f32)
    batch = native.NativeBatch(m, ep_np["friction"], cfg.threads)
    try:
      batch.set_state(s0["qpos"], s0["qvel"])
      k0 = 0
      while k0 < self.n_steps:
        n_here = min(self.chunk, self.n_steps - k0)
        rows = np.empty((n_here, cfg.episodes, sum(sizes)), f32)
        for j in range(n_here):
          x[:, : m.nq] = batch.qpos
          x[:, m.nq :] = batch.qvel
          sens = batch.step(head[:, :nu], self.base_body, head[:, nu : nu + 3])
          carry, packed = self._native_step_fn(carry, np.int32(k0 + j), x, sens.astype(f32), ep)
          packed = np.asarray(packed)
          head = packed[:, : nu + 3]
          rows[j] = packed[:, nu + 3 :]
        rows = np.swapaxes(rows, 0, 1)  # (B, n_here, fields)
        out, a = {}, 0
        for (name, shape), size in zip(layout, sizes):
          out[name] = rows[:, :, a : a + size].reshape((cfg.episodes, n_here) + shape)
          a += size
        yield k0, n_here, carry, out
        k0 += n_here
    finally:
      batch.close()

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
    t0, c0 = time.perf_counter(), time.process_time()
    chunks = self._mjx_chunks(ep_np, ep) if cfg.backend == "mjx" else self._native_chunks(ep_np, ep)
    bar = None
    if progress:
      from tqdm.auto import tqdm

      bar = tqdm(
        total=self.n_steps * cfg.episodes,
        unit="step",
        unit_scale=True,
        desc=f"recording {cfg.episodes} × {cfg.seconds:g} s ({cfg.backend})",
        dynamic_ncols=True,
      )
    comp = None if cfg.compression == "none" else cfg.compression
    je = cfg.joint_every
    compile_s = compile_cpu_s = None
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
      tc, cc = time.perf_counter(), time.process_time()
      for k0, n_here, carry, out in chunks:  # noqa: B007  (the last chunk's carry is read below)
        if compile_s is None:
          compile_s, compile_cpu_s = time.perf_counter() - tc, time.process_time() - cc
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
      # A fall counts within the horizon only (the MJX backend's last chunk may run past it).
      fell = n_alive < self.n_steps
      for i, name in enumerate(names):
        n = max(1, min(int(n_alive[i]), self.n_steps))
        nj = int(math.ceil(n / je))
        w.truncate(name, n, nj)
        w.set_attrs(
          name, {"fell": bool(fell[i]), "fall_time_s": n * bm.PHYSICS_DT_S if fell[i] else None, "n_steps": n}
        )
      wall, cpu = time.perf_counter() - t0, time.process_time() - c0
      w.set_attrs(None, {"wall_s": wall})
    if bar is not None:
      bar.close()
    sim_steps = self.n_steps * cfg.episodes
    return {
      "path": cfg.out,
      "backend": cfg.backend,
      "episodes": cfg.episodes,
      "fell": int(fell.sum()),
      "wall_s": wall,
      "cpu_s": cpu,
      "first_chunk_s": compile_s,
      "first_chunk_cpu_s": compile_cpu_s,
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
