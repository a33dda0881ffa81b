"""Sensor readout and noise for the biped, in code (MuJoCo's ``noise`` attribute is inert).

MuJoCo ignores the ``noise`` attribute of sensors since 3.1.4, so the clean
readings of :func:`readout` go through :func:`corrupt`, one call per physics
step inside the rollout's ``lax.scan``, with the biases carried in
:class:`NoiseState`. Everything is seeded through the JAX key passed in.

Default figures (:class:`NoiseConfig`) are those of a consumer MEMS IMU of
the BMI088 / ICM-42688 class and a 14-bit absolute joint encoder, rounded:

===================  ====================================  ============================
channel              white noise                           slow bias
===================  ====================================  ============================
gyro                 2.4e-4 rad/s/√Hz (0.014 °/s/√Hz)      initial σ 0.005 rad/s,
                                                           random walk 4e-5 rad/s/√s
accelerometer        1.5e-3 m/s²/√Hz (150 µg/√Hz)          initial σ 0.03 m/s²,
                                                           random walk 3e-4 m/s²/√s
orientation (AHRS)   0.005 rad per axis (small angle)      yaw drift random walk 2e-4 rad/√s
joint position       1e-4 rad + 14-bit quantisation        —
joint velocity       0.02 rad/s (differenced encoder)      —
contact force        2 N; flag = force > 15 N              —
===================  ====================================  ============================

A white-noise density ``n`` sampled at ``1/dt`` gives a per-sample standard
deviation ``n / sqrt(dt)``; a random walk of density ``b`` grows by
``b·sqrt(dt)`` per step. Setting a field to 0 turns that channel off;
:meth:`NoiseConfig.clean` turns everything off.
"""

from __future__ import annotations

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jp

from mjx_envs.biped import model as bm


@dataclasses.dataclass(frozen=True)
class NoiseConfig:
  """Per-channel sensor noise; units in the field names' comments."""

  gyro_noise_density: float = 2.4e-4  # rad/s/√Hz
  gyro_bias_init: float = 0.005  # rad/s, σ of the bias at t=0
  gyro_bias_walk: float = 4e-5  # rad/s/√s
  acc_noise_density: float = 1.5e-3  # m/s²/√Hz
  acc_bias_init: float = 0.03  # m/s²
  acc_bias_walk: float = 3e-4  # m/s²/√s
  quat_noise_rad: float = 0.005  # rad, per axis, white
  yaw_drift_walk: float = 2e-4  # rad/√s
  joint_pos_noise_rad: float = 1e-4  # rad, white
  joint_pos_bits: int = 14  # encoder resolution (0 = no quantisation)
  joint_vel_noise: float = 0.02  # rad/s, white
  contact_force_noise_n: float = 2.0  # N, white
  contact_threshold_n: float = 15.0  # N, flag = measured force > threshold

  def validate(self) -> NoiseConfig:
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      if f.name == "joint_pos_bits":
        if not (isinstance(v, int) and 0 <= v <= 32):
          raise ValueError(f"noise.{f.name}={v!r}: expected an integer in [0, 32]")
      elif not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"noise.{f.name}={v!r}: expected a finite number >= 0")
    return self

  @classmethod
  def clean(cls) -> NoiseConfig:
    """No noise, no bias, no quantisation (the contact threshold stays)."""
    zero = {
      f.name: 0 if f.name == "joint_pos_bits" else 0.0
      for f in dataclasses.fields(cls)
      if f.name != "contact_threshold_n"
    }
    return cls(**zero)

  def scaled(self, k: float) -> NoiseConfig:
    """Every noise and bias figure times ``k`` (for noise-level sweeps)."""
    out = {}
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      out[f.name] = v if f.name in ("joint_pos_bits", "contact_threshold_n") else v * k
    return NoiseConfig(**out)


class NoiseState(flax.struct.PyTreeNode):
  gyro_bias: jax.Array  # (3,)
  acc_bias: jax.Array  # (3,)
  yaw_drift: jax.Array  # ()


def readout(m, d) -> dict[str, jax.Array]:
  """Clean sensor values and ground truth of one MJX ``Data`` (after ``mjx.step``).

  Keys: ``quat, gyro, acc, q, qd, force`` (sensors) and ``base_pos, base_vel,
  base_quat, foot_pos`` (truth, world frame). ``base_vel`` is the world-frame
  linear velocity of the base/IMU origin (the free joint's qvel[0:3]).
  """
  sd = d.sensordata
  adr = _ADR
  return {
    "quat": sd[adr["imu_quat"][0] : adr["imu_quat"][1]],
    "gyro": sd[adr["imu_gyro"][0] : adr["imu_gyro"][1]],
    "acc": sd[adr["imu_acc"][0] : adr["imu_acc"][1]],
    "q": d.qpos[7:13],
    "qd": d.qvel[6:12],
    "force": jp.concatenate([sd[adr["touch_L"][0] : adr["touch_L"][1]], sd[adr["touch_R"][0] : adr["touch_R"][1]]]),
    "base_pos": d.qpos[0:3],
    "base_vel": d.qvel[0:3],
    "base_quat": d.qpos[3:7],
    "foot_pos": d.site_xpos[jp.asarray(_ADR["foot_site"])],
  }


_ADR = bm.ids(bm.load_model())


def init_noise(cfg: NoiseConfig, key: jax.Array) -> NoiseState:
  k1, k2 = jax.random.split(key)
  return NoiseState(
    gyro_bias=cfg.gyro_bias_init * jax.random.normal(k1, (3,)),
    acc_bias=cfg.acc_bias_init * jax.random.normal(k2, (3,)),
    yaw_drift=jp.zeros(()),
  )


def _quat_mul(a, b):
  aw, ax, ay, az = a[0], a[1], a[2], a[3]
  bw, bx, by, bz = b[0], b[1], b[2], b[3]
  return jp.stack(
    [
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
    ]
  )


def _small_rot(v):
  """Unit quaternion of the rotation vector ``v`` (exact, not first order)."""
  ang = jp.linalg.norm(v)
  half = 0.5 * ang
  s = jp.where(ang > 1e-12, jp.sin(half) / jp.maximum(ang, 1e-12), 0.5)
  return jp.concatenate([jp.cos(half)[None], s * v])


def corrupt(cfg: NoiseConfig, ns: NoiseState, clean: dict[str, jax.Array], key: jax.Array, dt: float = bm.PHYSICS_DT_S):
  """(noisy sensor dict, new NoiseState) for one step; truth keys pass through unchanged."""
  ks = jax.random.split(key, 8)
  sq = math.sqrt(dt)
  gb = ns.gyro_bias + cfg.gyro_bias_walk * sq * jax.random.normal(ks[0], (3,))
  ab = ns.acc_bias + cfg.acc_bias_walk * sq * jax.random.normal(ks[1], (3,))
  yd = ns.yaw_drift + cfg.yaw_drift_walk * sq * jax.random.normal(ks[2], ())
  out = dict(clean)
  out["gyro"] = clean["gyro"] + gb + cfg.gyro_noise_density / sq * jax.random.normal(ks[3], (3,))
  out["acc"] = clean["acc"] + ab + cfg.acc_noise_density / sq * jax.random.normal(ks[4], (3,))
  # Orientation error: a world-frame yaw drift times a body-frame white tilt.
  dq_world = jp.stack([jp.cos(0.5 * yd), 0.0 * yd, 0.0 * yd, jp.sin(0.5 * yd)])
  dq_body = _small_rot(cfg.quat_noise_rad * jax.random.normal(ks[5], (3,)))
  qn = _quat_mul(dq_world, _quat_mul(clean["quat"], dq_body))
  qn = qn / jp.linalg.norm(qn)
  out["quat"] = qn * jp.where(qn[0] < 0, -1.0, 1.0)  # keep w >= 0 (same rotation)
  q = clean["q"] + cfg.joint_pos_noise_rad * jax.random.normal(ks[6], (6,))
  if cfg.joint_pos_bits:
    lsb = 2 * math.pi / (2**cfg.joint_pos_bits)
    q = jp.round(q / lsb) * lsb
  out["q"] = q
  k7, k8 = jax.random.split(ks[7])
  out["qd"] = clean["qd"] + cfg.joint_vel_noise * jax.random.normal(k7, (6,))
  force = jp.maximum(clean["force"] + cfg.contact_force_noise_n * jax.random.normal(k8, (2,)), 0.0)
  out["force"] = force
  out["contact"] = (force > cfg.contact_threshold_n).astype(force.dtype)
  return out, NoiseState(gyro_bias=gb, acc_bias=ab, yaw_drift=yd)
