"""The report's IMU + leg-kinematics Kalman filter (§1.1-1.2) as a batched, differentiable JAX scan.

State (eqs. (1)-(2)), world frame: ``x = (p, v, p_l, p_r)`` in R^12. The report's ``p`` is the
centre of mass; here it is the **base (IMU) origin**: the IMU measures the base frame's motion,
the leg kinematics gives the feet relative to the base frame, and the dataset's ground truth is
the base origin, so estimating the base is exact where "COM" would need a varying offset.

Physically exact where the report is loose (each marked at the line):

* eq. (5): the accelerometer measures *specific force*, so ``a_world = R a_imu + g_world`` with
  ``g_world = (0, 0, -9.81)`` (the report writes ``R (a + g)``);
* eq. (9): ``B``'s position block is ``dt^2/2 I`` (the report's ``I_3`` is dimensionally wrong);
* eqs. (14)-(15): the angular velocity in ``omega x p_foot_body`` is the *body-frame* gyro rate;
* eq. (19): its second row is ``-R p_r`` (the report repeats ``p_l``);
* eq. (17): ``h`` is this model's foot-sphere radius (0.03 m), not the report's URDF value;
* eqs. (6)-(7), (13)-(15): the foot is a sphere of radius r that *rolls*: its contact point is
  at rest, its centre (the kinematic foot point) moves at ``w_shank x (r e_z)``. With
  ``roll_radius_m = r`` that velocity is added to the leg-odometry rows and to the stance
  feet's prediction (a known input); ``roll_radius_m = 0`` is the report's fixed point foot.
  On the recorded walks this is a ~10 % velocity scale bias in x (measured, notes/issue5.md).

Structure, the lever for speed: with a diagonal R (eq. 27), a diagonal Q (eq. 26) and every H
row (eq. 20) touching one world axis only, the 12x12 covariance stays block-diagonal *by axis*
for ever: three independent 4-state filters ``(p_c, v_c, p_l,c, p_r,c)``, c = x, y, z. Each is
updated by sequential scalar updates (exactly the joint update (23)-(25) for a diagonal R; the
sum of the sequential ``nu^2/s`` is the joint NIS). x and y see 4 rows each, z 6 (the two foot
heights, eq. (16)). Measurement construction (kinematics, rotations) does not depend on the
state, so it is done for every step at once, vectorised, before the scan; the scan carries
only 12 means and 3x4x4 covariances. ``tests/test_estimator_filter.py`` checks all of this
against a literal 12-state / 14-row float64 NumPy implementation (:mod:`estimator.numpy_ref`).

Contact gating (report §1.2, last paragraph): the rows of a foot with trust ``w`` in [0, 1] get
their variance, and that foot's Q block, multiplied by ``1 + (1 - w) * swing_scale``; ``w`` is
the contact flag times an optional trust ramp after touch-down (``ramp_s``, as MIT Cheetah's
estimator ramps trust over a window of the stance phase) and an optional contact-force ramp
(``force_full_n``: full trust at that normal force, so lift-off, when the force fades, is
distrusted causally too).
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from estimator import kinematics

G_WORLD = (0.0, 0.0, -9.81)
DEFAULT_DT_S = 0.001


@flax.struct.dataclass
class FilterParams:
  """Filter parameters, a pytree: the float leaves are differentiable, the rest static.

  Process noise is given per second (eq. (26): ``Q = dt * diag(q_pos I, q_vel I, q_foot_l I,
  q_foot_r I)``), measurement noise per sample (eq. (27)). Variances, not standard deviations.
  """
  q_pos: jax.Array        # m^2/s, base position random walk (report: 1)
  q_vel: jax.Array        # (m/s)^2/s, base velocity / IMU acceleration noise (report: 9.8)
  q_foot_l: jax.Array     # m^2/s, left foot position (report: noise_Ql)
  q_foot_r: jax.Array     # m^2/s, right foot position (report: noise_Qr)
  r_pos: jax.Array        # m^2, kinematic base-minus-foot position rows (report: noise_pfoot)
  r_vel: jax.Array        # (m/s)^2, leg-odometry velocity rows (report: noise_vfoot)
  r_height_l: jax.Array   # m^2, left foot height row, eq. (16) (report: noise_Rl)
  r_height_r: jax.Array   # m^2, right foot height row (report: noise_Rr)
  foot_height_m: jax.Array  # h of eqs. (16)-(17): foot-sphere centre height in stance
  swing_scale: jax.Array  # gating: variance x (1 + (1 - trust) * swing_scale)
  ramp_s: jax.Array       # trust ramp length after touch-down, s (0: off)
  force_full_n: jax.Array  # contact force at full trust, N (0: off)
  p0_pos: jax.Array       # initial variances: base position (m^2) ...
  p0_vel: jax.Array       # ... base velocity ((m/s)^2) ...
  p0_foot: jax.Array      # ... feet (m^2)
  roll_radius_m: jax.Array  # rolling foot-sphere radius (0: the report's fixed point foot)
  decimation: int = flax.struct.field(pytree_node=False, default=1)
  # "update": predict every step, measurement update only every `decimation` steps (the
  # issue's reading of report §1.3.2); "filter_dt": the whole filter only every `decimation`
  # steps with the physics dt (the report's literal bug: time steps that do not match).
  decimation_mode: str = flax.struct.field(pytree_node=False, default="update")
  joseph: bool = flax.struct.field(pytree_node=False, default=False)

  def astype(self, dtype) -> "FilterParams":
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


def _make(**kw) -> FilterParams:
  static = {k: kw.pop(k) for k in ("decimation", "decimation_mode", "joseph") if k in kw}
  return FilterParams(**{k: np.float32(v) for k, v in kw.items()}, **static)


def report_defaults(**overrides) -> FilterParams:
  """The report's eqs. (26)-(27) with its structure: Q = dt (I, 9.8 I, noise_Ql I, noise_Qr I).

  The report names noise_Ql, noise_Qr, noise_pfoot, noise_vfoot, noise_Rl, noise_Rr but its text
  gives no numbers (Fig. 1's settings did not survive); the values here are those of the demo
  estimator the report's code started from (foot process 0.002, foot position 0.001, foot
  velocity 0.1), with the foot-height rows at 0.01 so that noise_Ql,Qr < noise_Rl,Rr as the
  report requires. "A large value" for a foot in the air: swing_scale = 1e4 (our choice).
  """
  kw = dict(q_pos=1.0, q_vel=9.8, q_foot_l=0.002, q_foot_r=0.002, r_pos=0.001, r_vel=0.1,
            r_height_l=0.01, r_height_r=0.01, foot_height_m=0.03, swing_scale=1e4, ramp_s=0.0,
            force_full_n=0.0, p0_pos=1e-4, p0_vel=0.01, p0_foot=1e-4, roll_radius_m=0.0)
  kw.update(overrides)
  return _make(**kw)


def cheetah_defaults(**overrides) -> FilterParams:
  """MIT Cheetah's linear KF (Cheetah-Software ``PositionVelocityEstimator``): Q0 = (dt/20,
  9.8 dt/20, dt) times its process-noise gains (0.02, 0.02, 0.002); foot sensor noise
  0.001 m^2 (position), 0.1 (m/s)^2 (velocity), 0.001 m^2 (height); swing rows and Q scaled by
  1 + 100 (1 - trust); trust ramped over the first 20 % of a ~0.3 s stance."""
  kw = dict(q_pos=0.02 / 20.0, q_vel=9.8 * 0.02 / 20.0, q_foot_l=0.002, q_foot_r=0.002,
            r_pos=0.001, r_vel=0.1, r_height_l=0.001, r_height_r=0.001, foot_height_m=0.03,
            swing_scale=100.0, ramp_s=0.06, force_full_n=0.0, p0_pos=1e-4, p0_vel=0.01,
            p0_foot=1e-4, roll_radius_m=0.0)
  kw.update(overrides)
  return _make(**kw)


class Inputs(NamedTuple):
  """Per-step filter inputs, all computed before the scan (no state dependence).

  Shapes for one trajectory (a batch adds a leading B):
    dt_s: () step, s.
    valid: (T,) bool, False on padding (state left unchanged).
    predict: (T,) bool, run the prediction (eqs. (21)-(22)) at this step.
    update: (T,) bool, run the measurement update (eqs. (23)-(25)).
    u_world: (T, 3) eq. (5) acceleration, world frame, m/s^2.
    z_pos: (T, 2, 3) eqs. (11)-(12) ``-R p_foot_body`` = p - p_foot, world, m.
    z_vel: (T, 2, 3) eqs. (14)-(15) ``-R (w x p_foot_body + v_foot_body)``, world, m/s.
    trust: (T, 2) foot trust in [0, 1] (0 in the air).
    u_foot: (T, 2, 3) known foot-point velocity (the rolling sphere's centre), world, m/s.
    z_height: (T, 2) eq. (16) foot-height pseudo-measurement (``h`` of eq. (17) for a real
      robot on flat ground; a field so that a simulation can feed drawn values).
  """
  dt_s: jax.Array
  valid: jax.Array
  predict: jax.Array
  update: jax.Array
  u_world: jax.Array
  z_pos: jax.Array
  z_vel: jax.Array
  trust: jax.Array
  z_height: jax.Array
  u_foot: Optional[jax.Array] = None


class Estimates(NamedTuple):
  """Filter output per step (a batch adds a leading B).

    x: (T, 12) posterior mean (p, v, p_l, p_r), world frame (eq. (2) layout).
    P_axes: (T, 3, 4, 4) posterior covariance per world axis over (p_c, v_c, p_l,c, p_r,c), or
      None (``return_cov=False``); :func:`full_cov` assembles the 12x12.
    nis: (T,) normalised innovation squared of the in-contact rows (sum of nu^2/s).
    nis_dof: (T,) how many rows entered ``nis``.
    loglik: (T,) Gaussian log-likelihood of those rows' innovations.
  """
  x: jax.Array
  P_axes: Optional[jax.Array]
  nis: jax.Array
  nis_dof: jax.Array
  loglik: jax.Array


def quat_to_mat(q):
  """(..., 4) wxyz unit quaternion (world<-body) -> (..., 3, 3)."""
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  r = [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
       2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
       2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
  return jnp.stack(r, axis=-1).reshape(q.shape[:-1] + (3, 3))


def _matvec(M, v):
  """(..., 3, 3) @ (..., 3) without einsum (XLA CPU runs tiny batched dots slowly)."""
  return jnp.sum(M * v[..., None, :], axis=-1)


def _steps_since_touchdown(contact):
  """(..., T) 0/1 -> steps since the current stance began (large if in contact from the start)."""
  T = contact.shape[-1]
  idx = jnp.arange(T)
  off = jnp.where(contact > 0.5, -(10 ** 7), idx)
  last_off = jax.lax.associative_scan(jnp.maximum, off, axis=contact.ndim - 1)  # cummax (faster on CPU)
  return idx - last_off


def make_inputs(params: FilterParams, batch, dtype=jnp.float32, chain=None) -> Inputs:
  """Measurement model, vectorised over all steps: eqs. (5), (10)-(15) and the contact trust.

  ``batch`` is anything with the :class:`estimator.data.Batch` sensor fields, shaped (B, T, ...)
  or (T, ...): ``imu_quat, gyro, acc, q, qd, contact, contact_force, joint_fresh, mask`` and,
  optionally, ``meta['dt_s']`` (default 1 ms).
  """
  chain = chain or kinematics.default_chain()
  f = lambda a: jnp.asarray(a, dtype)
  quat, gyro, acc = f(batch.imu_quat), f(batch.gyro), f(batch.acc)
  q, qd = f(batch.q), f(batch.qd)
  contact = f(batch.contact)
  mask = jnp.asarray(batch.mask, bool)
  fresh = jnp.asarray(batch.joint_fresh, bool)
  meta = getattr(batch, "meta", None) or {}
  dt = float(meta.get("dt_s", meta.get("dt", DEFAULT_DT_S)))
  # Everything below is written on components (lists of (B, T) arrays) and stacked once at
  # the end: on XLA CPU this is ~3x faster than (..., 3, 3) products (see kinematics.py).
  comp = lambda a, n: [a[..., i] for i in range(n)]
  qw, qx, qy, qz = comp(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True), 4)
  R = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
       [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
       [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]]
  mv = lambda v: [R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2] for i in range(3)]
  a_b, w_b = comp(acc, 3), comp(gyro, 3)
  # eq. (5), physically exact: the IMU's specific force plus gravity.
  u_world = [a + g for a, g in zip(mv(a_b), G_WORLD)]
  p_b, v_b, w_rel = kinematics.foot_pos_vel_components(jnp, comp(q, 6), comp(qd, 6), chain,
                                                       omega=True)
  r_roll = jnp.asarray(params.roll_radius_m, dtype)
  z_pos, z_vel, u_foot = [], [], []
  for leg in range(2):
    z_pos.append([-c for c in mv(p_b[leg])])  # eqs. (11)-(12)
    wxp = kinematics._cross(w_b, p_b[leg])  # body-frame rate (eqs. (14)-(15))
    # rolling sphere: centre velocity w_shank,world x (r e_z) = r (w_y, -w_x, 0)
    w_shank = mv(kinematics._vadd(w_b, w_rel[leg]))
    roll = [r_roll * w_shank[1], -r_roll * w_shank[0], 0.0 * w_shank[2]]
    u_foot.append(roll)
    z_vel.append([-c + rc for c, rc in zip(mv(kinematics._vadd(wxp, v_b[leg])), roll)])
  u_world, z_pos, z_vel, u_foot = kinematics.materialize(jnp, (u_world, z_pos, z_vel, u_foot))
  like = acc[..., 0]
  u_world = kinematics._stack(jnp, u_world, like)
  z_pos = jnp.stack([kinematics._stack(jnp, z, like) for z in z_pos], axis=-2)
  z_vel = jnp.stack([kinematics._stack(jnp, z, like) for z in z_vel], axis=-2)
  u_foot = jnp.stack([kinematics._stack(jnp, z, like) for z in u_foot], axis=-2)
  # contact trust: the flag times the optional touch-down ramp and contact-force ramp
  steps = jnp.moveaxis(_steps_since_touchdown(jnp.moveaxis(contact, -1, -2)), -2, -1)
  ramp = jnp.where(params.ramp_s > 0,
                   jnp.clip(steps.astype(dtype) * dt / jnp.maximum(params.ramp_s, 1e-12), 0.0, 1.0),
                   1.0)
  force_w = jnp.where(params.force_full_n > 0,
                      jnp.clip(f(batch.contact_force) / jnp.maximum(params.force_full_n, 1e-12), 0.0, 1.0),
                      1.0)
  trust = contact * jnp.minimum(ramp, force_w)
  if params.decimation_mode not in ("update", "filter_dt"):
    raise ValueError(f"decimation_mode={params.decimation_mode!r}: expected 'update' or 'filter_dt'")
  T = mask.shape[-1]
  on_grid = (jnp.arange(T) % params.decimation) == 0  # report §1.3.2
  update = mask & fresh & on_grid
  predict = mask & (on_grid if params.decimation_mode == "filter_dt" else True)
  lead = mask.shape[:-1]
  return Inputs(dt_s=jnp.full(lead, dt, dtype), valid=mask, predict=predict, update=update,
                u_world=u_world, z_pos=z_pos, z_vel=z_vel, trust=trust,
                z_height=jnp.broadcast_to(jnp.asarray(params.foot_height_m, dtype), trust.shape),
                u_foot=u_foot)


def initial_state(params: FilterParams, inputs: Inputs):
  """x0, P0 for one trajectory from its first sample: horizontal base position 0 (the estimate's
  world frame has its origin under the start), height and feet from the kinematics with the
  stance feet at ``h``, velocity 0. Returns x (3, 4) per axis and P (3, 4, 4)."""
  dtype = inputs.u_world.dtype
  zp = inputs.z_pos[0]  # (2, 3): p - p_foot
  w = inputs.trust[0]
  wsum = jnp.sum(w)
  w_eff = jnp.where(wsum > 0, w / jnp.maximum(wsum, 1e-12), 0.5)
  pz = params.foot_height_m + jnp.sum(w_eff * zp[:, 2])
  p = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), pz])
  feet = p[None, :] - zp  # (2, 3)
  x = jnp.stack([p, jnp.zeros(3, dtype), feet[0], feet[1]], axis=-1)  # (3 axes, 4)
  d = jnp.stack([params.p0_pos, params.p0_vel, params.p0_foot, params.p0_foot]).astype(dtype)
  P = jnp.broadcast_to(jnp.diag(d), (3, 4, 4))
  return x, P


def _scalar_update(x, P, i, j, z, r, active):
  """One scalar measurement ``z = x[i] - x[j] + noise(r)`` (j=None: ``z = x[i]``) on per-axis
  states x (..., 4), P (..., 4, 4): eqs. (23)-(25) for one row of H. Returns x, P and the row's
  (nu^2/s, log-likelihood) masked by ``active`` (rows of a foot in the air are excluded)."""
  Ph = P[..., :, i] if j is None else P[..., :, i] - P[..., :, j]
  hx = x[..., i] if j is None else x[..., i] - x[..., j]
  s = (Ph[..., i] if j is None else Ph[..., i] - Ph[..., j]) + r  # H P H^T + R
  nu = z - hx
  k = Ph / s[..., None]  # eq. (23)
  x = x + k * nu[..., None]  # eq. (24)
  P = P - k[..., :, None] * Ph[..., None, :]  # eq. (25), (I - K H) P, symmetric for scalar rows
  e = nu * nu / s
  ll = -0.5 * (jnp.log(2 * jnp.pi * s) + e)
  return x, P, jnp.where(active, e, 0.0), jnp.where(active, ll, 0.0)


def _joseph_update(x, P, i, j, z, r, active):
  """Same as :func:`_scalar_update` with the Joseph form (I-KH)P(I-KH)^T + K R K^T."""
  n = P.shape[-1]
  h = jnp.zeros((n,), P.dtype).at[i].set(1.0)
  if j is not None:
    h = h.at[j].set(-1.0)
  Ph = jnp.einsum("...ab,b->...a", P, h)
  s = jnp.einsum("...a,a->...", Ph, h) + r
  nu = z - jnp.einsum("...a,a->...", x, h)
  k = Ph / s[..., None]
  x = x + k * nu[..., None]
  ikh = jnp.eye(n, dtype=P.dtype) - k[..., :, None] * h[None, :]
  P = jnp.einsum("...ab,...bc,...dc->...ad", ikh, P, ikh) + r[..., None, None] * k[..., :, None] * k[..., None, :]
  e = nu * nu / s
  ll = -0.5 * (jnp.log(2 * jnp.pi * s) + e)
  return x, P, jnp.where(active, e, 0.0), jnp.where(active, ll, 0.0)


def _step(params: FilterParams, carry, inp):
  """One filter step for one trajectory. carry: x (3, 4), P (3, 4, 4) per axis."""
  x, P = carry
  dt_s, valid, do_pred, do_upd, u, z_pos, z_vel, trust, z_h, u_foot = inp
  dtype = x.dtype
  one = jnp.ones((), dtype)
  gate = one + (one - trust) * params.swing_scale  # (2,) variance inflation of each foot
  # ---- prediction, eqs. (21)-(22) with A, B of eq. (9) -----------------------------------
  dtp = jnp.where(do_pred & valid, dt_s, 0.0)
  xp = x.at[:, 0].add(dtp * x[:, 1] + 0.5 * dtp * dtp * u).at[:, 1].add(dtp * u)  # B: dt^2/2, dt
  xp = xp.at[:, 2:4].add(dtp * jnp.swapaxes(u_foot, 0, 1))  # rolling feet (0 for a point foot)
  # A P A^T for A = [[1, dt], [0, 1]] on the (p, v) pair of each axis
  Pp = P.at[:, 0, :].add(dtp * P[:, 1, :])
  Pp = Pp.at[:, :, 0].add(dtp * Pp[:, :, 1])
  q_diag = dtp * jnp.stack([params.q_pos * one, params.q_vel * one,
                            params.q_foot_l * gate[0], params.q_foot_r * gate[1]])  # eq. (26)
  Pp = Pp + jnp.eye(4, dtype=dtype) * q_diag
  # ---- update, eqs. (23)-(25) as scalar rows of H (eq. (20)), R diagonal (eq. (27)) ---------
  upd = _joseph_update if params.joseph else _scalar_update
  act = trust > 0
  xu, Pu = xp, Pp
  nis = jnp.zeros((), dtype)
  ll = jnp.zeros((), dtype)
  rows = [  # (state i, state j, z (3,), r, foot)
      (0, 2, z_pos[0], params.r_pos * gate[0], 0),  # p - p_l, eq. (11)
      (0, 3, z_pos[1], params.r_pos * gate[1], 1),  # p - p_r, eq. (12)
      (1, None, z_vel[0], params.r_vel * gate[0], 0),  # v, eq. (14)
      (1, None, z_vel[1], params.r_vel * gate[1], 1),  # v, eq. (15)
  ]
  for i, j, z, r, foot in rows:  # all three axes at once
    xu, Pu, e, l = upd(xu, Pu, i, j, z, jnp.broadcast_to(r, (3,)), act[foot])
    nis, ll = nis + jnp.sum(e), ll + jnp.sum(l)
  for i, r, foot in ((2, params.r_height_l * gate[0], 0), (3, params.r_height_r * gate[1], 1)):
    xz, Pz, e, l = upd(xu[2], Pu[2], i, None, z_h[foot], r * one, act[foot])  # eq. (16), z only
    xu, Pu = xu.at[2].set(xz), Pu.at[2].set(Pz)
    nis, ll = nis + e, ll + l
  Pu = 0.5 * (Pu + jnp.swapaxes(Pu, -1, -2))
  do = do_upd & valid
  x_new = jnp.where(do, xu, xp)
  P_new = jnp.where(do, Pu, Pp)
  dof = jnp.where(do, 7.0 * act[0].astype(dtype) + 7.0 * act[1].astype(dtype), 0.0)
  nis = jnp.where(do, nis, 0.0)
  ll = jnp.where(do, ll, 0.0)
  return (x_new, P_new), (x_new, P_new, nis, dof, ll)


def axes_to_state(x_axes):
  """(..., 3 axes, 4) -> (..., 12) in eq. (2)'s order (p, v, p_l, p_r)."""
  return jnp.reshape(jnp.swapaxes(x_axes, -1, -2), x_axes.shape[:-2] + (12,))


def full_cov(P_axes):
  """(..., 3, 4, 4) per-axis covariances -> (..., 12, 12) in eq. (2)'s order (NumPy or JAX)."""
  xp = np if isinstance(P_axes, np.ndarray) else jnp
  out = xp.zeros(P_axes.shape[:-3] + (12, 12), P_axes.dtype)
  idx = np.arange(4) * 3
  for c in range(3):
    ii = idx + c
    if xp is np:
      out[..., ii[:, None], ii[None, :]] = P_axes[..., c, :, :]
    else:
      out = out.at[..., ii[:, None], ii[None, :]].set(P_axes[..., c, :, :])
  return out


def filter_trajectory(params: FilterParams, inputs: Inputs, return_cov: bool = False,
                      init=None, unroll: int = 1, remat: bool = False) -> Estimates:
  """The filter over one trajectory's :class:`Inputs` (no batch axis): ``lax.scan`` over time.

  ``remat`` recomputes each step in the backward pass (``jax.checkpoint``): gradients through
  a long scan then store only the carry per step."""
  x0, P0 = initial_state(params, inputs) if init is None else init
  xs = (jnp.broadcast_to(inputs.dt_s, inputs.valid.shape), inputs.valid, inputs.predict,
        inputs.update, inputs.u_world, inputs.z_pos, inputs.z_vel, inputs.trust, inputs.z_height,
        jnp.zeros_like(inputs.z_pos) if inputs.u_foot is None else inputs.u_foot)

  def step(carry, inp):
    carry, (x, P, nis, dof, ll) = _step(params, carry, inp)
    return carry, (x, P if return_cov else None, nis, dof, ll)

  if remat:
    step = jax.checkpoint(step)

  _, (x, P, nis, dof, ll) = jax.lax.scan(step, (x0, P0), xs, unroll=unroll)
  return Estimates(x=axes_to_state(x), P_axes=P, nis=nis, nis_dof=dof, loglik=ll)


def filter_inputs(params: FilterParams, inputs: Inputs, return_cov: bool = False,
                  unroll: int = 1, remat: bool = False) -> Estimates:
  """The filter over a padded batch of :class:`Inputs` (leading B): ``vmap(lax.scan)``."""
  return jax.vmap(functools.partial(filter_trajectory, params, return_cov=return_cov,
                                    unroll=unroll, remat=remat))(inputs)


class SensorBatch(NamedTuple):
  """The sensor fields of :class:`estimator.data.Batch` as traced arrays (inside jit)."""
  imu_quat: jax.Array
  gyro: jax.Array
  acc: jax.Array
  q: jax.Array
  qd: jax.Array
  contact: jax.Array
  contact_force: jax.Array
  joint_fresh: jax.Array
  mask: jax.Array
  meta: dict


@functools.partial(jax.jit, static_argnames=("meta_dt", "return_cov", "dtype", "unroll"))
def _run(params, batch_arrays, meta_dt, return_cov, dtype, unroll):
  b = SensorBatch(**batch_arrays, meta={"dt_s": meta_dt})
  inputs = make_inputs(params.astype(dtype), b, dtype)
  return filter_inputs(params.astype(dtype), inputs, return_cov, unroll)


SENSOR_FIELDS = ("imu_quat", "gyro", "acc", "q", "qd", "contact", "contact_force", "joint_fresh",
                 "mask")


def sensor_arrays(batch) -> dict:
  """The sensor fields of a Batch as a dict (what :func:`run_filter` jits over)."""
  return {k: getattr(batch, k) for k in SENSOR_FIELDS}


def batch_dt(batch) -> float:
  meta = getattr(batch, "meta", None) or {}
  return float(meta.get("dt_s", meta.get("dt", DEFAULT_DT_S)))


def run_filter(params: FilterParams, batch, dtype=jnp.float32, return_cov: bool = False,
               unroll: int = 1, shard: Optional[bool] = None) -> Estimates:
  """``jit(vmap(lax.scan))`` of the filter over a padded Batch (B, T, ...); pure in its arrays.

  float64 needs ``with jax.enable_x64(True):`` around the call (and the params).
  ``shard`` (default: when there are several devices) splits the batch over ``jax.devices()``
  (trajectories are independent: no communication); B is padded to a multiple of the device
  count with masked copies, which are dropped from the result.
  """
  dtype = jnp.dtype(dtype)
  if dtype == jnp.float64 and not jax.config.jax_enable_x64:
    raise ValueError("run_filter(dtype=float64) needs 64-bit JAX: call it inside "
                     "`with jax.enable_x64(True):`")
  arrays = sensor_arrays(batch)
  devices = jax.devices()
  if shard is None:
    shard = len(devices) > 1
  B = int(np.shape(arrays["mask"])[0])
  if shard and len(devices) > 1:
    pad = (-B) % len(devices)
    if pad:
      arrays = {k: np.concatenate([np.asarray(v), np.repeat(np.asarray(v)[-1:], pad, 0)])
                for k, v in arrays.items()}
      arrays["mask"][B:] = False
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    arrays = jax.device_put(arrays, spec)
    est = _run(params, arrays, batch_dt(batch), return_cov, dtype, unroll)
    return jax.tree_util.tree_map(lambda a: a[:B], est)
  return _run(params, arrays, batch_dt(batch), return_cov, dtype, unroll)


PRESETS = {"report": report_defaults, "cheetah": cheetah_defaults}


def params_to_dict(params: FilterParams) -> dict:
  """JSON-able dict of every field (floats, plus the static ones)."""
  out = {k: float(np.asarray(getattr(params, k))) for k in FilterParams.__dataclass_fields__
         if k not in ("decimation", "decimation_mode", "joseph")}
  out.update(decimation=int(params.decimation), decimation_mode=str(params.decimation_mode),
             joseph=bool(params.joseph))
  return out


def params_from_dict(d: dict) -> FilterParams:
  """Inverse of :func:`params_to_dict`; ``{"base": "report"|"cheetah", field: value, ...}`` with
  any subset of fields (the rest from the preset, default ``cheetah``)."""
  d = dict(d)
  base = d.pop("base", "cheetah")
  if base not in PRESETS:
    raise ValueError(f"params base={base!r}: expected one of {sorted(PRESETS)}")
  unknown = sorted(set(d) - set(FilterParams.__dataclass_fields__))
  if unknown:
    raise ValueError(f"unknown filter parameter(s) {unknown}; valid: "
                     f"{sorted(FilterParams.__dataclass_fields__)}")
  return PRESETS[base](**d)
