"""What the biped's programs share: the episode config, one episode sampler, one fall rule, one chunked scan.

``python -m mjx_envs.biped.record`` (datasets) and ``python -m mjx_envs.biped.walk_eval`` (the
controller's evaluation) both roll a vmapped batch of randomised walking episodes with the
controller in the loop. Each episode draws a command (forward speed, optional lateral speed and
yaw rate), a floor friction, one horizontal push on the base and a perturbed start, all from
:func:`sample_episodes` (NumPy, from the config's seed), so the same seed and episode fields give
the same episodes in both programs. The batch is advanced in chunks by a jitted ``lax.scan``
(:func:`scan_chunk`); each chunk goes to the host, so memory stays bounded by one chunk.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np

from mjx_envs._mjx import mjx
from mjx_envs.biped import model as bm

FALL_HEIGHT_M = 0.35
FALL_TILT_RAD = math.radians(45.0)


def field(default, help_: str, **metadata):
  """A config field with its ``--help`` text (meaning and unit)."""
  return dataclasses.field(default=default, metadata={"help": help_, **metadata})


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
  """The randomised walking episodes, as both biped programs draw them (see :func:`sample_episodes`)."""

  episodes: int = field(256, "number of episodes (one vmapped batch)")
  seconds: float = field(20.0, "length of each episode (before any fall), s")
  seed: int = field(0, "seed of commands, frictions, pushes and starts")
  vx_min: float = field(0.2, "lowest commanded forward speed, m/s")
  vx_max: float = field(1.0, "highest commanded forward speed, m/s")
  vy_max: float = field(0.0, "commanded lateral speed drawn from U(-vy_max, vy_max), m/s")
  yaw_rate_max: float = field(0.0, "commanded yaw rate drawn from U(-max, max), rad/s")
  friction_min: float = field(0.4, "lowest floor friction coefficient")
  friction_max: float = field(1.0, "highest floor friction coefficient")
  push_min_n: float = field(10.0, "smallest horizontal push on the base, N")
  push_max_n: float = field(30.0, "largest horizontal push on the base, N")
  push_seconds: float = field(0.1, "push duration, s (one push per episode, random direction)")
  push_earliest_s: float = field(2.0, "pushes start in [push_earliest_s, max(push_earliest_s, seconds - 1)], s")
  chunk_seconds: float = field(1.0, "simulated seconds per jitted chunk (bounds host memory; one progress tick)")

  def _need(self, cond: bool, name: str, what: str) -> None:
    if not cond:
      raise ValueError(f"{type(self).__name__}.{name}={getattr(self, name)!r}: expected {what}")

  def validate(self):
    """Raise ValueError naming the field for any value out of range; returns ``self``."""
    need = self._need
    need(isinstance(self.episodes, int) and self.episodes >= 1, "episodes", "an integer >= 1")
    need(self.seconds > 0, "seconds", "> 0")
    need(0 <= self.vx_min <= self.vx_max, "vx_min", "0 <= vx_min <= vx_max")
    need(self.vy_max >= 0, "vy_max", ">= 0")
    need(self.yaw_rate_max >= 0, "yaw_rate_max", ">= 0")
    need(0 < self.friction_min <= self.friction_max <= 5, "friction_min", "0 < friction_min <= friction_max <= 5")
    need(0 <= self.push_min_n <= self.push_max_n, "push_min_n", "0 <= push_min_n <= push_max_n")
    need(self.push_seconds >= 0, "push_seconds", ">= 0")
    need(self.push_earliest_s >= 0, "push_earliest_s", ">= 0")
    need(self.chunk_seconds > 0, "chunk_seconds", "> 0")
    return self

  def init_sigmas(self) -> tuple[float, float, float]:
    """σ of the start's perturbation: (joint angles rad, base velocity m/s and joint rates rad/s,
    base roll and pitch rad); each program's config says which of its fields they are."""
    raise NotImplementedError

  @property
  def n_steps(self) -> int:
    """Physics steps per episode."""
    return int(round(self.seconds / bm.PHYSICS_DT_S))

  @property
  def chunk_steps(self) -> int:
    """Physics steps per jitted chunk."""
    return max(1, int(round(self.chunk_seconds / bm.PHYSICS_DT_S)))


def sample_episodes(cfg: EpisodeConfig) -> dict[str, np.ndarray]:
  """Per-episode randomisation from ``cfg.seed`` (NumPy; leading axis = episode).

  Keys: ``command`` (B, 3) (vx, vy, yaw rate), ``friction`` (B,), ``push_time_s`` (B,),
  ``push_force_n`` (B, 3) (horizontal, random direction), and the start's perturbation
  ``joint_noise`` (B, 6) rad, ``vel_noise`` (B, 9) (base m/s, joints rad/s), ``tilt_noise``
  (B, 2) rad (roll, pitch), scaled by :meth:`EpisodeConfig.init_sigmas`.
  """
  rng = np.random.default_rng(cfg.seed)
  n = cfg.episodes
  joint_sigma, vel_sigma, tilt_sigma = cfg.init_sigmas()
  ang = rng.uniform(-math.pi, math.pi, n)
  mag = rng.uniform(cfg.push_min_n, cfg.push_max_n, n)
  latest = max(cfg.push_earliest_s, cfg.seconds - 1.0)
  return {
    "command": np.stack(
      [
        rng.uniform(cfg.vx_min, cfg.vx_max, n),
        rng.uniform(-cfg.vy_max, cfg.vy_max, n),
        rng.uniform(-cfg.yaw_rate_max, cfg.yaw_rate_max, n),
      ],
      -1,
    ),
    "friction": rng.uniform(cfg.friction_min, cfg.friction_max, n),
    "push_time_s": rng.uniform(cfg.push_earliest_s, latest, n),
    "push_force_n": np.stack([mag * np.cos(ang), mag * np.sin(ang), np.zeros(n)], -1),
    "joint_noise": joint_sigma * rng.standard_normal((n, 6)),
    "vel_noise": vel_sigma * rng.standard_normal((n, 9)),
    "tilt_noise": tilt_sigma * rng.standard_normal((n, 2)),
  }


def initial_states(mj_model: mujoco.MjModel, ep: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
  """The perturbed starts, float64 NumPy (native ``mj_forward`` per episode, on its own floor friction).

  The joints and the base roll/pitch are perturbed, the base is lowered or raised until the lower
  foot rests on the floor, and the base and joints get small random velocities. Keys: ``qpos``
  (B, nq), ``qvel`` (B, nv), and what the first control call reads: ``sensordata`` (B, nsensordata)
  and ``site_xpos`` (B, nsite, 3).
  """
  n = ep["joint_noise"].shape[0]
  m = mj_model
  friction0 = m.geom_friction[:, 0].copy()
  d = mujoco.MjData(m)
  foot = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f) for f in bm.FEET]
  qpos, qvel = np.zeros((n, m.nq)), np.zeros((n, m.nv))
  sens, sites = np.zeros((n, m.nsensordata)), np.zeros((n, m.nsite, 3))
  try:
    for i in range(n):
      m.geom_friction[:, 0] = ep["friction"][i]
      mujoco.mj_resetData(m, d)
      d.qpos[:] = bm.stand_qpos()
      d.qpos[7:] += ep["joint_noise"][i]
      r, p = ep["tilt_noise"][i]
      quat = np.zeros(4)
      mujoco.mju_euler2Quat(quat, np.array([r, p, 0.0]), "xyz")
      d.qpos[3:7] = quat
      mujoco.mj_kinematics(m, d)
      d.qpos[2] -= min(d.site_xpos[foot, 2]) - bm.FOOT_RADIUS_M
      d.qvel[0:3] = ep["vel_noise"][i, 0:3]
      d.qvel[6:12] = ep["vel_noise"][i, 3:9]
      mujoco.mj_forward(m, d)
      qpos[i], qvel[i], sens[i], sites[i] = d.qpos, d.qvel, d.sensordata, d.site_xpos
  finally:
    m.geom_friction[:, 0] = friction0
  return {"qpos": qpos, "qvel": qvel, "sensordata": sens, "site_xpos": sites}


def initial_data(mj_model: mujoco.MjModel, ep: dict[str, np.ndarray]):
  """``(mjx.Model, batched mjx.Data)`` of the perturbed starts of :func:`initial_states`."""
  s = initial_states(mj_model, ep)
  n = s["qpos"].shape[0]
  # Only the state and what the first control call reads (sensors, site positions) are per
  # episode: mjx.step recomputes the rest (a jitted vmap(mjx.forward) here would be a second
  # long compile of the pipeline).
  mx = mjx.put_model(mj_model)
  d0 = mjx.make_data(mx)
  batched = jax.tree.map(lambda x: jp.broadcast_to(x, (n,) + x.shape), d0)
  f32 = jp.float32
  return mx, batched.replace(
    qpos=jp.asarray(s["qpos"], f32),
    qvel=jp.asarray(s["qvel"], f32),
    sensordata=jp.asarray(s["sensordata"], f32),
    site_xpos=jp.asarray(s["site_xpos"], f32),
  )


def fallen(qpos: jax.Array) -> jax.Array:
  """The fall rule: base below 0.35 m or tilted over 45° (``qpos`` (..., 13); NumPy or JAX)."""
  x, y = qpos[..., 4], qpos[..., 5]
  up_z = 1.0 - 2.0 * (x * x + y * y)  # world z of the body z axis
  return (qpos[..., 2] < FALL_HEIGHT_M) | (up_z < math.cos(FALL_TILT_RAD))


StepFn = Callable[[Any, jax.Array], tuple[Any, Any]]


def scan_chunk(step: StepFn, carry, k0: jax.Array, chunk_steps: int, record_every: int = 1):
  """``chunk_steps`` steps ``k0, k0 + 1, ...`` of ``step(carry, k) -> (carry, out)``.

  Keeps every ``record_every``-th step's ``out`` (the last of each group): returns
  ``(carry, outs)`` with a leading axis of ``chunk_steps // record_every`` (jit it, or call it
  inside a jitted function).
  """

  def group(c, k1):
    c, outs = jax.lax.scan(step, c, k1 + jp.arange(record_every))
    return c, jax.tree.map(lambda a: a[-1], outs)

  return jax.lax.scan(group, carry, k0 + jp.arange(0, chunk_steps, record_every))


def run_chunks(chunk_fn, carry, n_steps: int, chunk_steps: int) -> Iterator[tuple[int, int, Any, Any]]:
  """Drive a jitted ``chunk_fn(carry, k0) -> (carry, outs)`` over ``n_steps`` steps on the host.

  Yields ``(k0, n_here, carry, outs)`` per chunk, ``outs`` copied to NumPy; ``n_here`` is how many
  of the chunk's ``chunk_steps`` steps lie within ``n_steps`` (the last chunk runs whole).
  """
  k0 = 0
  while k0 < n_steps:
    carry, outs = chunk_fn(carry, jp.int32(k0))
    outs = jax.tree.map(np.asarray, outs)
    n_here = min(chunk_steps, n_steps - k0)
    yield k0, n_here, carry, outs
    k0 += n_here
