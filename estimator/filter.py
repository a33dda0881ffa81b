"""The report's IMU + leg-kinematics Kalman filter (§1.1-1.2) for N feet as a batched, differentiable JAX scan.

State (eqs. (1)-(2)) generalised to N feet, world frame: ``x = (p, v, p_foot_1, ..., p_foot_N)`` in
R^(6 + 3N); the report's biped is N = 2 (``x = (p, v, p_l, p_r)``, R^12) and MIT Cheetah's linear
KF is N = 4, through the same code. Each foot brings its own rows of eqs. (11)-(16): position
``p - p_foot_i``, leg-odometry velocity, foot height. The robot (feet, joints, chain constants) is
a static :class:`estimator.robot.Robot`, by default the dataset's (``robot.from_meta``), which is
the project's biped when the log carries no robot file. The report's ``p`` is the
centre of mass; here it is the **base (IMU) origin**: the IMU measures the base frame's motion,
the leg kinematics gives the feet relative to the base frame, and the dataset's ground truth is
the base origin, so estimating the base is exact where "COM" would need a varying offset.

Physically exact where the report is loose (each marked at the line):

* eq. (5): the accelerometer measures *specific force*, so ``a_world = R a_imu + g_world`` with
  ``g_world = (0, 0, -9.81)`` (the report writes ``R (a + g)``);
* eq. (9): ``B``'s position block is ``dt^2/2 I`` (the report's ``I_3`` is dimensionally wrong);
* eqs. (14)-(15): the angular velocity in ``omega x p_foot_body`` is the *body-frame* gyro rate;
* eq. (19): its second row is ``-R p_r`` (the report repeats ``p_l``); row i is ``-R p_foot_i``;
* eq. (17): ``h`` is this model's foot-sphere radius (0.03 m), not the report's URDF value;
* eqs. (6)-(7), (13)-(15): the foot is a sphere of radius r that *rolls*: its contact point is
  at rest, its centre (the kinematic foot point) moves at ``w_shank x (r e_z)``. With
  ``roll_radius_m = r`` that velocity is added to the leg-odometry rows and to the stance
  feet's prediction (a known input); ``roll_radius_m = 0`` is the report's fixed point foot.
  On the recorded walks this is a ~10 % velocity scale bias in x (measured, notes/issue5.md).

Per-foot noise: ``q_foot_l``/``q_foot_r`` and ``r_height_l``/``r_height_r`` are the biped's
feet 0 and 1; with N != 2 feet every foot takes the ``_l`` value (the presets and
:mod:`estimator.tune` keep both sides equal).

Structure, the lever for speed: with a diagonal R (eq. 27), a diagonal Q (eq. 26) and every H
row (eq. 20) touching one world axis only, the (6+3N)^2 covariance stays block-diagonal *by axis*
for ever: three independent (2+N)-state filters ``(p_c, v_c, p_foot_1,c, ..., p_foot_N,c)``,
c = x, y, z. Each is updated by sequential scalar updates (exactly the joint update (23)-(25) for
a diagonal R; the sum of the sequential ``nu^2/s`` is the joint NIS). x and y see 2N rows each,
z 3N (the foot heights, eq. (16)). With isotropic parameters (every Q, R, gate and P0 is one scalar per block)
the x and y filters see the same rows with the same noise from the same start, so their
covariances are identical for all time: it and its gains are computed once for both means, and
only z differs. Measurement construction (kinematics, rotations) does not depend on the state,
so it is done for every step at once, vectorised, before the scan. The scan step is written by
hand batch-last (means (S, 3, B), covariances (2, S, S, B), S = 2 + N, inputs time-major (T, B))
rather than as ``vmap`` of a per-trajectory step: on XLA CPU the batch-first (B, 3, S, S) layout
vectorises badly, and the per-step kernels must read plain buffers, not fused slices of the
input arrays (measured; see :func:`_scan_bl`). :func:`filter_step` is the literal per-axis
step, public for one-sample use (closed loop) and the tests' reference.
``tests/test_estimator_filter.py`` checks all of this against a literal (6+3N)-state / 7N-row
float64 NumPy implementation (:mod:`estimator.numpy_ref`), for the biped and for N = 4.

Contact gating (report §1.2, last paragraph): the rows of a foot with trust ``w`` in [0, 1] get
their variance, and that foot's Q block, multiplied by ``1 + (1 - w) * swing_scale``; ``w`` is
the contact flag times an optional trust ramp after touch-down (``ramp_s``, as MIT Cheetah's
estimator ramps trust over a window of the stance phase) and an optional contact-force ramp
(``force_full_n``: full trust at that normal force, so lift-off, when the force fades, is
distrusted causally too).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from estimator import robot as robot_lib
from toolkit import rotations

G_WORLD = (0.0, 0.0, -9.81)
DEFAULT_DT_S = 0.001


@flax.struct.dataclass
class FilterParams:
  """Filter parameters, a pytree: the float leaves are differentiable, the rest static.

  Process noise is given per second (eq. (26): ``Q = dt * diag(q_pos I, q_vel I, q_foot_l I,
  q_foot_r I)``), measurement noise per sample (eq. (27)). Variances, not standard deviations.
  """

  q_pos: jax.Array  # m^2/s, base position random walk (report: 1)
  q_vel: jax.Array  # (m/s)^2/s, base velocity / IMU acceleration noise (report: 9.8)
  q_foot_l: jax.Array  # m^2/s, left foot position (report: noise_Ql)
  q_foot_r: jax.Array  # m^2/s, right foot position (report: noise_Qr)
  r_pos: jax.Array  # m^2, kinematic base-minus-foot position rows (report: noise_pfoot)
  r_vel: jax.Array  # (m/s)^2, leg-odometry velocity rows (report: noise_vfoot)
  r_height_l: jax.Array  # m^2, left foot height row, eq. (16) (report: noise_Rl)
  r_height_r: jax.Array  # m^2, right foot height row (report: noise_Rr)
  foot_height_m: jax.Array  # h of eqs. (16)-(17): foot-sphere centre height in stance
  swing_scale: jax.Array  # gating: variance x (1 + (1 - trust) * swing_scale)
  ramp_s: jax.Array  # trust ramp length after touch-down, s (0: off)
  force_full_n: jax.Array  # contact force at full trust, N (0: off)
  p0_pos: jax.Array  # initial variances: base position (m^2) ...
  p0_vel: jax.Array  # ... base velocity ((m/s)^2) ...
  p0_foot: jax.Array  # ... feet (m^2)
  roll_radius_m: jax.Array  # rolling foot-sphere radius (0: the report's fixed point foot)
  decimation: int = flax.struct.field(pytree_node=False, default=1)
  # "update": predict every step, measurement update only every `decimation` steps (the
  # issue's reading of report §1.3.2); "filter_dt": the whole filter only every `decimation`
  # steps with the physics dt (the report's literal bug: time steps that do not match).
  decimation_mode: str = flax.struct.field(pytree_node=False, default="update")
  joseph: bool = flax.struct.field(pytree_node=False, default=False)

  def astype(self, dtype) -> FilterParams:
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


def foot_noise(params: FilterParams, n_feet: int):
  """Per-foot (q_foot, r_height) lists of length ``n_feet``: the biped's (l, r) for N = 2, the
  ``_l`` values for every foot otherwise."""
  if n_feet == 2:
    return [params.q_foot_l, params.q_foot_r], [params.r_height_l, params.r_height_r]
  return [params.q_foot_l] * n_feet, [params.r_height_l] * n_feet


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
  kw = dict(
    q_pos=1.0,
    q_vel=9.8,
    q_foot_l=0.002,
    q_foot_r=0.002,
    r_pos=0.001,
    r_vel=0.1,
    r_height_l=0.01,
    r_height_r=0.01,
    foot_height_m=0.03,
    swing_scale=1e4,
    ramp_s=0.0,
    force_full_n=0.0,
    p0_pos=1e-4,
    p0_vel=0.01,
    p0_foot=1e-4,
    roll_radius_m=0.0,
  )
  kw.update(overrides)
  return _make(**kw)


def cheetah_defaults(**overrides) -> FilterParams:
  """MIT Cheetah's linear KF (Cheetah-Software ``PositionVelocityEstimator``): Q0 = (dt/20,
  9.8 dt/20, dt) times its process-noise gains (0.02, 0.02, 0.002); foot sensor noise
  0.001 m^2 (position), 0.1 (m/s)^2 (velocity), 0.001 m^2 (height); swing rows and Q scaled by
  1 + 100 (1 - trust); trust ramped over the first 20 % of a ~0.3 s stance."""
  kw = dict(
    q_pos=0.02 / 20.0,
    q_vel=9.8 * 0.02 / 20.0,
    q_foot_l=0.002,
    q_foot_r=0.002,
    r_pos=0.001,
    r_vel=0.1,
    r_height_l=0.001,
    r_height_r=0.001,
    foot_height_m=0.03,
    swing_scale=100.0,
    ramp_s=0.06,
    force_full_n=0.0,
    p0_pos=1e-4,
    p0_vel=0.01,
    p0_foot=1e-4,
    roll_radius_m=0.0,
  )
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
    z_pos: (T, N, 3) eqs. (11)-(12) ``-R p_foot_body`` = p - p_foot, world, m.
    z_vel: (T, N, 3) eqs. (14)-(15) ``-R (w x p_foot_body + v_foot_body)``, world, m/s.
    trust: (T, N) foot trust in [0, 1] (0 in the air).
    u_foot: (T, N, 3) known foot-point velocity (the rolling sphere's centre), world, m/s.
    z_height: (T, N) eq. (16) foot-height pseudo-measurement (``h`` of eq. (17) for a real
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
  u_foot: jax.Array | None = None


class Estimates(NamedTuple):
  """Filter output per step (a batch adds a leading B).

  x: (T, 6 + 3N) posterior mean (p, v, p_foot_1, ..., p_foot_N), world frame (eq. (2) layout).
  P_axes: (T, 3, 2 + N, 2 + N) posterior covariance per world axis over (p_c, v_c, p_foot_i,c),
    or None (``return_cov=False``); :func:`full_cov` assembles the (6+3N)^2 matrix.
  nis: (T,) normalised innovation squared of the in-contact rows (sum of nu^2/s).
  nis_dof: (T,) how many rows entered ``nis``.
  loglik: (T,) Gaussian log-likelihood of those rows' innovations.
  """

  x: jax.Array
  P_axes: jax.Array | None
  nis: jax.Array
  nis_dof: jax.Array
  loglik: jax.Array


def _matvec(M, v):
  """(..., 3, 3) @ (..., 3) without einsum (XLA CPU runs tiny batched dots slowly)."""
  return jnp.sum(M * v[..., None, :], axis=-1)


def _steps_since_touchdown(contact, axis=-1):
  """0/1 contact flags -> steps since the current stance began along ``axis`` (the time axis;
  large if in contact from the start)."""
  axis = axis % contact.ndim
  T = contact.shape[axis]
  idx = jnp.arange(T).reshape((T,) + (1,) * (contact.ndim - 1 - axis))
  off = jnp.where(contact > 0.5, -(10**7), idx)
  last_off = jax.lax.associative_scan(jnp.maximum, off, axis=axis)  # cummax (faster on CPU)
  return idx - last_off


def _time_terms(params: FilterParams, s: dict, time_axis: int):
  """Steps since each foot's touch-down and the decimation grid for whole sequences (time along
  ``time_axis``), as :func:`_measurement` takes them."""
  mask = s["mask"]
  T = mask.shape[time_axis]
  t_axis = time_axis % mask.ndim
  on_grid = ((jnp.arange(T) % params.decimation) == 0).reshape((T,) + (1,) * (mask.ndim - 1 - t_axis))
  return [_steps_since_touchdown(c, time_axis) for c in s["contact"]], on_grid


def _trust(params: FilterParams, contact, force, steps, dt: float, dtype):
  """Contact trust: the flag times the optional touch-down ramp and contact-force ramp."""
  ramp = jnp.where(
    params.ramp_s > 0, jnp.clip(steps.astype(dtype) * dt / jnp.maximum(params.ramp_s, 1e-12), 0.0, 1.0), 1.0
  )
  force_w = jnp.where(params.force_full_n > 0, jnp.clip(force / jnp.maximum(params.force_full_n, 1e-12), 0.0, 1.0), 1.0)
  return contact * jnp.minimum(ramp, force_w)


def _measurement(params: FilterParams, s: dict, dt: float, dtype, steps, on_grid, robot=None) -> dict:
  """The measurement model on component arrays (any common shape, e.g. (B, T)).
  ``steps``: steps since each foot's touch-down (None: no ``trust``),
  ``on_grid``: the decimation grid (report §1.3.2), both broadcastable to the components.

  ``s``: lists of components ``quat[4], gyro[3], acc[3], q[J], qd[J], contact[N], force[N]`` and
  the arrays ``mask``, ``fresh`` (bool). Returns components: ``u[3]``, ``z_pos[leg][3]``,
  ``z_vel[leg][3]``, ``u_foot[leg][3]``, ``trust[N]`` and the bool arrays ``update``, ``predict``.
  ``robot``: the :class:`estimator.robot.Robot` (default the biped).
  Written on components (lists of arrays): on XLA CPU ~3x faster than (..., 3, 3) products
  (see estimator/robot.py). Run it in the sensors' own (B, T) layout: computed on time-major
  transposes of the sensors it was ~2x slower (each fused kernel read the (B, T, k) arrays
  with a stride of T*k floats per trajectory).
  """
  quat = s["quat"]
  qn = jnp.sqrt(sum(c * c for c in quat))
  qw, qx, qy, qz = (c / qn for c in quat)
  R = rotations.quat_to_mat_components(qw, qx, qy, qz)
  mv = lambda v: [R[i][0] * v[0] + R[i][1] * v[1] + R[i][2] * v[2] for i in range(3)]
  a_b, w_b = s["acc"], s["gyro"]
  # eq. (5), physically exact: the IMU's specific force plus gravity.
  u_world = [a + g for a, g in zip(mv(a_b), G_WORLD)]
  p_b, v_b, w_rel = robot_lib.foot_pos_vel_components(jnp, s["q"], s["qd"], robot, omega=True)
  r_roll = jnp.asarray(params.roll_radius_m, dtype)
  n_feet = len(p_b)
  z_pos, z_vel, u_foot = [], [], []
  for leg in range(n_feet):
    z_pos.append([-c for c in mv(p_b[leg])])  # eqs. (11)-(12)
    wxp = robot_lib.cross(w_b, p_b[leg])  # body-frame rate (eqs. (14)-(15))
    # rolling sphere: centre velocity w_shank,world x (r e_z) = r (w_y, -w_x, 0)
    w_shank = mv(robot_lib.vadd(w_b, w_rel[leg]))
    roll = [r_roll * w_shank[1], -r_roll * w_shank[0], 0.0 * w_shank[2]]
    u_foot.append(roll)
    z_vel.append([-c + rc for c, rc in zip(mv(robot_lib.vadd(wxp, v_b[leg])), roll)])
  # contact trust (steps None: left to the scan, which counts the steps since touch-down)
  trust = (
    None
    if steps is None
    else [_trust(params, s["contact"][leg], s["force"][leg], steps[leg], dt, dtype) for leg in range(n_feet)]
  )
  if params.decimation_mode not in ("update", "filter_dt"):
    raise ValueError(f"decimation_mode={params.decimation_mode!r}: expected 'update' or 'filter_dt'")
  mask, fresh = s["mask"], s["fresh"]
  update = mask & fresh & on_grid  # report §1.3.2
  predict = mask & (on_grid if params.decimation_mode == "filter_dt" else True)
  return dict(u=u_world, z_pos=z_pos, z_vel=z_vel, u_foot=u_foot, trust=trust, update=update, predict=predict)


def _sensor_components(batch, dtype):
  """Sensor fields of a (B, T, ...) or (T, ...) batch as component lists (views of the last axis)."""
  f = lambda a: jnp.asarray(a, dtype)
  comp = lambda a: [f(a)[..., i] for i in range(np.shape(a)[-1])]
  flat = lambda a: jnp.asarray(a, bool)
  return dict(
    quat=comp(batch.imu_quat),
    gyro=comp(batch.gyro),
    acc=comp(batch.acc),
    q=comp(batch.q),
    qd=comp(batch.qd),
    contact=comp(batch.contact),
    force=comp(batch.contact_force),
    mask=flat(batch.mask),
    fresh=flat(batch.joint_fresh),
  )


def make_inputs(params: FilterParams, batch, dtype=jnp.float32, robot=None) -> Inputs:
  """Measurement model, vectorised over all steps: eqs. (5), (10)-(15) and the contact trust.

  ``batch`` is anything with the :class:`estimator.data.Batch` sensor fields, shaped (B, T, ...)
  or (T, ...): ``imu_quat, gyro, acc, q (J), qd (J), contact (N), contact_force (N), joint_fresh,
  mask`` and, optionally, ``meta['dt_s']`` (default 1 ms). ``robot``: default the biped.
  """
  meta = getattr(batch, "meta", None) or {}
  dt = float(meta.get("dt_s", meta.get("dt", DEFAULT_DT_S)))
  robot = robot or batch_robot(batch)
  check_robot(robot, np.shape(batch.q)[-1], np.shape(batch.contact)[-1])
  s = _sensor_components(batch, dtype)
  m = _measurement(params, s, dt, dtype, *_time_terms(params, s, -1), robot=robot)
  like = s["acc"][0]
  stack = robot_lib.stack_components
  u_world, z_pos, z_vel, u_foot = robot_lib.materialize(jnp, (m["u"], m["z_pos"], m["z_vel"], m["u_foot"]))
  u_world = stack(jnp, u_world, like)
  z_pos = jnp.stack([stack(jnp, z, like) for z in z_pos], axis=-2)
  z_vel = jnp.stack([stack(jnp, z, like) for z in z_vel], axis=-2)
  u_foot = jnp.stack([stack(jnp, z, like) for z in u_foot], axis=-2)
  trust = jnp.stack(m["trust"], axis=-1)
  lead = s["mask"].shape[:-1]
  return Inputs(
    dt_s=jnp.full(lead, dt, dtype),
    valid=s["mask"],
    predict=m["predict"],
    update=m["update"],
    u_world=u_world,
    z_pos=z_pos,
    z_vel=z_vel,
    trust=trust,
    z_height=jnp.broadcast_to(jnp.asarray(params.foot_height_m, dtype), trust.shape),
    u_foot=u_foot,
  )


def initial_state(params: FilterParams, inputs: Inputs):
  """x0, P0 for one trajectory from its first sample: horizontal base position 0 (the estimate's
  world frame has its origin under the start), height and feet from the kinematics with the
  stance feet at ``h``, velocity 0. Returns x (3, 2 + N) per axis and P (3, 2 + N, 2 + N)."""
  dtype = inputs.u_world.dtype
  zp = inputs.z_pos[0]  # (N, 3): p - p_foot
  n_feet = zp.shape[0]
  w = inputs.trust[0]
  wsum = jnp.sum(w)
  w_eff = jnp.where(wsum > 0, w / jnp.maximum(wsum, 1e-12), 1.0 / n_feet)
  pz = params.foot_height_m + jnp.sum(w_eff * zp[:, 2])
  p = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), pz])
  feet = p[None, :] - zp  # (N, 3)
  x = jnp.stack([p, jnp.zeros(3, dtype), *[feet[i] for i in range(n_feet)]], axis=-1)  # (3 axes, 2 + N)
  d = jnp.stack([params.p0_pos, params.p0_vel] + [params.p0_foot] * n_feet).astype(dtype)
  P = jnp.broadcast_to(jnp.diag(d), (3, 2 + n_feet, 2 + n_feet))
  return x, P


def _scalar_update(x, P, i, j, z, r, active):
  """One scalar measurement ``z = x[i] - x[j] + noise(r)`` (j=None: ``z = x[i]``) on per-axis
  states x (..., S), P (..., S, S): eqs. (23)-(25) for one row of H. Returns x, P and the row's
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


class StepInput(NamedTuple):
  """One step of :class:`Inputs` for one trajectory (the fields without the time axis)."""

  dt_s: jax.Array
  valid: jax.Array
  predict: jax.Array
  update: jax.Array
  u_world: jax.Array
  z_pos: jax.Array
  z_vel: jax.Array
  trust: jax.Array
  z_height: jax.Array
  u_foot: jax.Array


def filter_step(params: FilterParams, carry, inp: StepInput):
  """One filter step for one trajectory, the literal per-axis form: eqs. (21)-(25).

  Args:
    params: filter parameters.
    carry: x (3, 2 + N), P (3, 2 + N, 2 + N) per world axis.
    inp: the step's :class:`StepInput` (``u_foot`` (N, 3), zeros for a point foot).

  Returns:
    ((x, P), (x, P, nis, nis_dof, loglik)) after the step.
  """
  x, P = carry
  dt_s, valid, do_pred, do_upd, u, z_pos, z_vel, trust, z_h, u_foot = inp
  dtype = x.dtype
  n_feet = trust.shape[-1]
  q_foot, r_height = foot_noise(params, n_feet)
  one = jnp.ones((), dtype)
  gate = one + (one - trust) * params.swing_scale  # (N,) variance inflation of each foot
  # ---- prediction, eqs. (21)-(22) with A, B of eq. (9) -----------------------------------
  dtp = jnp.where(do_pred & valid, dt_s, 0.0)
  xp = x.at[:, 0].add(dtp * x[:, 1] + 0.5 * dtp * dtp * u).at[:, 1].add(dtp * u)  # B: dt^2/2, dt
  xp = xp.at[:, 2:].add(dtp * jnp.swapaxes(u_foot, 0, 1))  # rolling feet (0 for a point foot)
  # A P A^T for A = [[1, dt], [0, 1]] on the (p, v) pair of each axis
  Pp = P.at[:, 0, :].add(dtp * P[:, 1, :])
  Pp = Pp.at[:, :, 0].add(dtp * Pp[:, :, 1])
  q_diag = dtp * jnp.stack(
    [params.q_pos * one, params.q_vel * one] + [q_foot[f] * gate[f] for f in range(n_feet)]
  )  # eq. (26)
  Pp = Pp + jnp.eye(2 + n_feet, dtype=dtype) * q_diag
  # ---- update, eqs. (23)-(25) as scalar rows of H (eq. (20)), R diagonal (eq. (27)) ---------
  upd = _joseph_update if params.joseph else _scalar_update
  act = trust > 0
  xu, Pu = xp, Pp
  nis = jnp.zeros((), dtype)
  ll = jnp.zeros((), dtype)
  feet = range(n_feet)
  rows = [(0, 2 + f, z_pos[f], params.r_pos * gate[f], f) for f in feet]  # p - p_foot_f, eqs. (11)-(12)
  rows += [(1, None, z_vel[f], params.r_vel * gate[f], f) for f in feet]  # v, eqs. (14)-(15)
  for i, j, z, r, foot in rows:  # all three axes at once
    xu, Pu, e, l = upd(xu, Pu, i, j, z, jnp.broadcast_to(r, (3,)), act[foot])
    nis, ll = nis + jnp.sum(e), ll + jnp.sum(l)
  for i, r, foot in ((2 + f, r_height[f] * gate[f], f) for f in feet):
    xz, Pz, e, l = upd(xu[2], Pu[2], i, None, z_h[foot], r * one, act[foot])  # eq. (16), z only
    xu, Pu = xu.at[2].set(xz), Pu.at[2].set(Pz)
    nis, ll = nis + e, ll + l
  Pu = 0.5 * (Pu + jnp.swapaxes(Pu, -1, -2))
  do = do_upd & valid
  x_new = jnp.where(do, xu, xp)
  P_new = jnp.where(do, Pu, Pp)
  dof = jnp.where(do, _dof(act, dtype), 0.0)
  nis = jnp.where(do, nis, 0.0)
  ll = jnp.where(do, ll, 0.0)
  return (x_new, P_new), (x_new, P_new, nis, dof, ll)


def _dof(act, dtype):
  """Rows per in-contact foot: 3 position, 3 velocity, 1 height (7 each)."""
  dof = 7.0 * act[0].astype(dtype)
  for f in range(1, act.shape[0]):
    dof = dof + 7.0 * act[f].astype(dtype)
  return dof


def axes_to_state(x_axes):
  """(..., 3 axes, 2 + N) -> (..., 6 + 3N) in eq. (2)'s order (p, v, p_foot_1, ..., p_foot_N)."""
  return jnp.reshape(jnp.swapaxes(x_axes, -1, -2), x_axes.shape[:-2] + (3 * x_axes.shape[-1],))


def full_cov(P_axes):
  """(..., 3, S, S) per-axis covariances (S = 2 + N) -> (..., 3S, 3S) in eq. (2)'s order (NumPy or JAX)."""
  xp = np if isinstance(P_axes, np.ndarray) else jnp
  S = P_axes.shape[-1]
  out = xp.zeros(P_axes.shape[:-3] + (3 * S, 3 * S), P_axes.dtype)
  idx = np.arange(S) * 3
  for c in range(3):
    ii = idx + c
    if xp is np:
      out[..., ii[:, None], ii[None, :]] = P_axes[..., c, :, :]
    else:
      out = out.at[..., ii[:, None], ii[None, :]].set(P_axes[..., c, :, :])
  return out


# ---- the batch-last scan (what run_filter, filter_inputs and filter_trajectory run) -------------
#
# Hand-written on components rather than on (3, 4, 4) blocks, for XLA CPU: ``vmap`` of the
# per-trajectory step puts the batch first, (B, 3, 4, 4) with tiny trailing dims, which XLA
# vectorises badly and splits into ~27 kernels per step. Here every mean entry and every unique
# covariance entry (of a symmetric (2+N)^2) is one (B,) vector and each step is a pure elementwise
# graph over B, inputs time-major (T, B). With isotropic parameters (Q, R, gates and P0 are
# scalars per block, so always) the x and y covariances are identical for all time: same H rows,
# same noise, same start. ``share_xy`` computes that covariance and its gains once for both means;
# only z (the two foot-height rows) differs. An explicit ``init`` may differ per axis: then
# three covariances are carried (``share_xy=False``). :func:`_step` is the literal per-axis form.

_SLAB_MAX_B = 8
_LANES = 16
_XY_SHARED = (0, 0, 1)  # axis -> covariance group
_PER_AXIS = (0, 1, 2)


def _bl_step(params: FilterParams, gmap, joseph: bool, carry, inp):
  """One step for a batch, batch last. carry: x (2 + N states, 3 axes, B), P (G, 2 + N, 2 + N, B);
  ``gmap[c]`` is the covariance group of axis c (x, y share one when ``gmap == (0, 0, 1)``)."""
  x, P = carry
  dtype = x.dtype
  one = jnp.ones((), dtype)
  dtp, do = inp["dtp"], inp["do"]  # (B,)
  stack = lambda cs: jnp.stack([jnp.zeros_like(dtp) if c is None else c for c in cs])
  trust = stack(inp["trust"])  # (N, B)
  n_feet = trust.shape[0]
  feet = range(n_feet)
  q_foot, r_height = foot_noise(params, n_feet)
  gate = one + (one - trust) * params.swing_scale  # variance inflation of each foot
  act = trust > 0
  gm = np.asarray(gmap)
  # ---- prediction, eqs. (21)-(22) with A, B of eq. (9) -----------------------------------
  u = stack(inp["u"])  # (3, B)
  uf = [stack(f) for f in inp["u_foot"]]  # rolling feet (0 for a point foot)
  xp = jnp.stack([x[0] + (dtp * x[1] + 0.5 * dtp * dtp * u), x[1] + dtp * u] + [x[2 + f] + dtp * uf[f] for f in feet])
  # A P A^T for A = [[1, dt], [0, 1]] on the (p, v) pair of each axis
  Pp = jnp.concatenate([(P[:, 0] + dtp * P[:, 1])[:, None], P[:, 1:]], axis=1)
  Pp = jnp.concatenate([(Pp[:, :, 0] + dtp * Pp[:, :, 1])[:, :, None], Pp[:, :, 1:]], axis=2)
  q_diag = jnp.stack([dtp * params.q_pos, dtp * params.q_vel] + [dtp * (q_foot[f] * gate[f]) for f in feet])  # eq. (26)
  Pp = Pp + jnp.asarray(np.eye(2 + n_feet), dtype)[None, :, :, None] * q_diag[None, None]
  # ---- update, eqs. (23)-(25) as scalar rows of H (eq. (20)), R diagonal (eq. (27)) ---------
  zh = inp.get("z_height") or [None] * n_feet
  zh = [params.foot_height_m * one if z is None else z for z in zh]
  rows = [(0, 2 + f, stack(inp["z_pos"][f]), params.r_pos, f, False) for f in feet]  # p - p_foot, eqs. (11)-(12)
  rows += [(1, None, stack(inp["z_vel"][f]), params.r_vel, f, False) for f in feet]  # v, eqs. (14)-(15)
  rows += [(2 + f, None, zh[f], r_height[f], f, True) for f in feet]  # eq. (16), z only
  xu, Pu = xp, Pp
  nis = jnp.zeros_like(dtp)
  ll = jnp.zeros_like(dtp)
  log2pi = np.log(2 * np.pi)
  for i, j, z, r, foot, z_only in rows:
    Pg = Pu[gm[2] : gm[2] + 1] if z_only else Pu
    Ph = Pg[:, :, i] if j is None else Pg[:, :, i] - Pg[:, :, j]  # (G, 4, B)
    s = (Ph[:, i] if j is None else Ph[:, i] - Ph[:, j]) + r * gate[foot]  # H P H^T + R
    k = Ph / s[:, None]  # eq. (23)
    Pn = Pg - k[:, :, None] * Ph[:, None, :]  # eq. (25), (I - K H) P
    if joseph:  # (I - K H) P (I - K H)^T + K R K^T
      Wh = Pn[:, :, i] if j is None else Pn[:, :, i] - Pn[:, :, j]
      Pn = Pn - Wh[:, :, None] * k[:, None, :] + (r * gate[foot]) * (k[:, :, None] * k[:, None, :])
    xa = xu[:, 2:3] if z_only else xu
    kx, sx = (k, s) if z_only else (k[gm], s[gm])
    nu = z - (xa[i] if j is None else xa[i] - xa[j])
    xn = xa + jnp.swapaxes(kx, 0, 1) * nu  # eq. (24)
    e = nu * nu / sx
    l = -0.5 * (jnp.log(sx) + log2pi + e)
    nis = nis + jnp.where(act[foot], jnp.sum(e, 0), 0.0)
    ll = ll + jnp.where(act[foot], jnp.sum(l, 0), 0.0)
    if z_only:
      xu = jnp.concatenate([xu[:, :2], xn], 1)
      Pu = Pn if Pu.shape[0] == 1 else jnp.concatenate([Pu[: gm[2]], Pn, Pu[gm[2] + 1 :]], 0)
    else:
      xu, Pu = xn, Pn
  Pu = 0.5 * (Pu + jnp.swapaxes(Pu, 1, 2))
  x_new = jnp.where(do, xu, xp)
  P_new = jnp.where(do, Pu, Pp)
  dof = jnp.where(do, _dof(act, dtype), 0.0)
  return (x_new, P_new), (x_new, P_new, jnp.where(do, nis, 0.0), dof, jnp.where(do, ll, 0.0))


def _initial_state_bl(params: FilterParams, z_pos0, trust0, dtype):
  """:func:`initial_state` for a batch: z_pos0 [leg][3], trust0 [N] of (B,) at t = 0.
  Returns x (2 + N, 3, B) and the (2 + N, 2 + N, B) covariance every axis starts from."""
  n_feet = len(trust0)
  wsum = trust0[0]
  for w in trust0[1:]:
    wsum = wsum + w
  w_eff = [jnp.where(wsum > 0, w / jnp.maximum(wsum, 1e-12), 1.0 / n_feet) for w in trust0]
  hz = w_eff[0] * z_pos0[0][2]
  for f in range(1, n_feet):
    hz = hz + w_eff[f] * z_pos0[f][2]
  pz = params.foot_height_m + hz
  zero = jnp.zeros_like(pz)
  p = [zero, zero, pz]
  x = jnp.stack(
    [jnp.stack(p), jnp.stack([zero] * 3)] + [jnp.stack([p[c] - z_pos0[f][c] for c in range(3)]) for f in range(n_feet)]
  )
  d = jnp.stack([params.p0_pos, params.p0_vel] + [params.p0_foot] * n_feet).astype(dtype)
  P = jnp.broadcast_to(jnp.diag(d)[:, :, None], (2 + n_feet, 2 + n_feet) + pz.shape)
  return x, P


def _fetcher(leaves, dtype, slab: bool):
  """Row t of the K input arrays (T, B) as one (K, B) array: ``slab`` copies them into one
  (K, T, B) array first (one fetch kernel per step), else one small kernel per array and step."""
  T = leaves[0].shape[0]
  if slab:
    X = jnp.zeros((len(leaves), T, leaves[0].shape[1]), dtype)
    for k, a in enumerate(leaves):  # slab by slab (a concatenate compiles to scalar code)
      X = X.at[k].set(a.astype(dtype))
    return lambda t: jax.lax.dynamic_index_in_dim(X, jnp.minimum(t, T - 1), 1, keepdims=False)
  return lambda t: jnp.stack(
    [jax.lax.dynamic_index_in_dim(a, jnp.minimum(t, T - 1), 0, keepdims=False).astype(dtype) for a in leaves]
  )


def _steps(params, gmap, tree, is_bool, fetch, n_steps, carry, t0, return_cov, unroll, remat, direct_out, dt_s):
  """``n_steps`` of :func:`_bl_step` over the inputs ``fetch`` gives (local row j -> (K, B)),
  local step j being global step ``t0 + j`` (where ``direct_out`` writes its estimates).
  carry: (xP, j, row j, bufs, last_off). Returns the carry and, without ``direct_out``, the
  stacked per-step outputs."""
  step = functools.partial(_bl_step, params, tuple(gmap), bool(params.joseph))
  gm = np.asarray(gmap)
  dtype = carry[0][0].dtype
  n_state = carry[0][0].shape[0]
  n_feet = n_state - 2

  def body(carry, _):
    xP, j, cur, bufs, last_off = carry
    t = t0 + j
    nxt = fetch(j + 1)
    inp = jax.tree_util.tree_unflatten(tree, [cur[k] > 0.5 if b else cur[k] for k, b in enumerate(is_bool)])
    if inp.get("trust") is None:  # steps since touch-down = t - last step off contact
      c = jnp.stack(inp["contact"])
      last_off = jnp.where(c > 0.5, last_off, t)
      inp["trust"] = [
        _trust(params, inp["contact"][leg], inp["force"][leg], t - last_off[leg], dt_s, dtype) for leg in range(n_feet)
      ]
    xP, (x, P, nis, dof, ll) = step(xP, inp)
    x = x.reshape((3 * n_state,) + x.shape[2:])  # eq. (2) order
    if direct_out:
      put = lambda buf, v: jax.lax.dynamic_update_index_in_dim(buf, v, t, 1)
      bx, bs, bp = bufs
      bufs = (
        put(bx, x.T),
        jax.lax.dynamic_update_index_in_dim(bs, jnp.stack([nis, dof, ll]), t, 2),
        None if bp is None else put(bp, jnp.moveaxis(P[gm], -1, 0)),
      )
      return (xP, j + 1, nxt, bufs, last_off), None
    out = jnp.concatenate([x, jnp.stack([nis, dof, ll])])
    return (xP, j + 1, nxt, bufs, last_off), (out, P if return_cov else None)

  if remat:
    body = jax.checkpoint(body)
  return jax.lax.scan(body, carry, None, length=n_steps, unroll=unroll)


def _out_buffers(B, T, n_state, dtype, return_cov):
  """The (B, T, ...) estimate buffers ``direct_out`` writes into: x, (nis, dof, loglik), P."""
  return (
    jnp.zeros((B, T, 3 * n_state), dtype),
    jnp.zeros((3, B, T), dtype),
    jnp.zeros((B, T, 3, n_state, n_state), dtype) if return_cov else None,
  )


def _estimates(bufs) -> Estimates:
  bx, bs, bp = bufs
  return Estimates(x=bx, P_axes=bp, nis=bs[0], nis_dof=bs[1], loglik=bs[2])


def _scan_bl(
  params: FilterParams,
  tm: dict,
  x0,
  P0,
  gmap,
  return_cov: bool,
  unroll: int = 1,
  remat: bool = False,
  direct_out: bool = False,
  dt_s: float = DEFAULT_DT_S,
) -> Estimates:
  """The filter over time-major batch-last inputs ``tm`` (entries (T, B), or None) from x0
  (S, 3, B) and P0 (G, S, S, B), S = 2 + N. Returns Estimates shaped (B, T, ...).

  Each step's inputs, a (K, B) row gathered from the K (T, B) input arrays, are fetched one step
  ahead into the carry: XLA CPU then runs the step's kernels on plain buffers (``scan`` over
  ``xs`` fuses a dynamic slice into every kernel: measured ~1.6x slower). Up to ``_SLAB_MAX_B``
  trajectories the inputs are first copied into one (K, T, B) array so that the fetch is one
  kernel per step (the step's fixed cost dominates there); above, that copy of whole sequences
  costs more than it saves. Both give the same numbers (only the data movement differs).
  ``direct_out`` (forward only: not for gradients) writes each step's estimates straight into
  (B, T, ...) buffers carried by the scan instead of stacking (T, ..., B) and transposing."""
  leaves, tree = jax.tree_util.tree_flatten(tm)
  dtype = x0.dtype
  n_state = x0.shape[0]
  n_feet = n_state - 2
  T, B = leaves[0].shape
  is_bool = [a.dtype == bool for a in leaves]
  fetch = _fetcher(leaves, dtype, B <= _SLAB_MAX_B)
  bufs = _out_buffers(B, T, n_state, dtype, return_cov) if direct_out else None
  carry = ((x0, P0), jnp.zeros((), jnp.int32), fetch(0), bufs, jnp.full((n_feet, B), -(10**7), jnp.int32))
  t0 = jnp.zeros((), jnp.int32)
  carry, ys = _steps(params, gmap, tree, is_bool, fetch, T, carry, t0, return_cov, unroll, remat, direct_out, dt_s)
  if direct_out:
    return _estimates(carry[3])
  out, P = ys
  out = jnp.transpose(out, (2, 0, 1))  # (T, 3S + 3, B) -> (B, T, 3S + 3)
  P_axes = None
  if return_cov:  # (T, G, S, S, B) -> (B, T, 3, S, S)
    P_axes = jnp.transpose(jnp.take(P, np.asarray(gmap), axis=1), (4, 0, 1, 2, 3))
  n = 3 * n_state
  return Estimates(x=out[..., :n], P_axes=P_axes, nis=out[..., n], nis_dof=out[..., n + 1], loglik=out[..., n + 2])


def _scan_chunked(
  params: FilterParams, arrays: dict, dt: float, dtype, robot, return_cov: bool, unroll: int, chunk: int
):
  """:func:`_bl_from_sensors` and :func:`_scan_bl` (``direct_out``) interleaved over time chunks
  of ``chunk`` steps: the measurement model of one chunk, then its steps, chunk after chunk.

  Whole-sequence inputs are 25 (T, B) arrays written once, to freshly mapped memory (a page fault
  per 4 KiB, every call), and read back once from RAM. A chunk's inputs stay in cache and are
  rewritten in place chunk after chunk; they are copied into one (K, C, B) slab, so that each
  step fetches its inputs with one kernel. The equations are those of the whole-sequence form
  (float64 equal to 1e-12, float32 to rounding: XLA fuses the kernels differently).

  The first chunk runs only its first ``r = T - (n - 1) chunk`` steps (the rest masked: no
  prediction, no update, no touch-down), the later ones are whole; the masked steps' estimate
  slots are overwritten by the next chunk."""
  B, T = arrays["mask"].shape
  C = min(chunk, T)
  n = -(-T // C)
  r = T - (n - 1) * C
  S = 2 + robot.n_feet
  starts = jnp.maximum(0, jnp.arange(n, dtype=jnp.int32) * C - (C - r))
  sl = lambda a, s: jax.lax.dynamic_slice_in_dim(a, s, C, axis=1)

  def chunk_inputs(c, s, held):
    # copied into buffers of C + 1 steps carried by the loop: the measurement model then reads
    # plain buffers, not dynamic slices of the whole sequences fused into each of its kernels
    held = {k: jax.lax.dynamic_update_slice_in_dim(held[k], sl(v, s), 0, axis=1) for k, v in arrays.items()}
    ch = {k: v[:, :C] for k, v in held.items()}
    live = (c > 0) | (jnp.arange(C) < r)  # (C,): the first chunk's tail is masked
    ch["mask"] = ch["mask"] & live
    ch["contact"] = jnp.where(live[:, None], ch["contact"], jnp.ones((), ch["contact"].dtype))
    return held, _bl_from_sensors(params, SensorBatch(**ch, meta={"dt_s": dt}), dt, dtype, robot, s)

  def outer(carry, cs):
    c, s = cs
    xP, bufs, last_off, held = carry
    held, (tm, x0, P0) = chunk_inputs(c, s, held)
    first = c == 0
    xP = (jnp.where(first, x0, xP[0]), jnp.where(first, jnp.stack([P0, P0]), xP[1]))
    leaves, tree = jax.tree_util.tree_flatten(tm)
    fetch = _fetcher(leaves, dtype, True)
    is_bool = [a.dtype == bool for a in leaves]
    inner = (xP, jnp.zeros((), jnp.int32), fetch(0), bufs, last_off)
    inner, _ = _steps(params, _XY_SHARED, tree, is_bool, fetch, C, inner, s, return_cov, unroll, False, True, dt)
    return (inner[0], inner[3], inner[4], held), None

  xP = (jnp.zeros((S, 3, B), dtype), jnp.zeros((2, S, S, B), dtype))
  bufs = _out_buffers(B, T, S, dtype, return_cov)
  held = {k: jnp.zeros((B, C + 1) + v.shape[2:], v.dtype) for k, v in arrays.items()}
  carry = (xP, bufs, jnp.full((robot.n_feet, B), -(10**7), jnp.int32), held)
  carry, _ = jax.lax.scan(outer, carry, (jnp.arange(n, dtype=jnp.int32), starts))
  return _estimates(carry[1])


def _inputs_to_bl(inputs: Inputs) -> dict:
  """Batched :class:`Inputs` (B, T, ...) -> the time-major batch-last dict of :func:`_scan_bl`."""
  tcomp = lambda a: list(jnp.moveaxis(a, (0, 1), (-1, -2)))  # (B, T, n) -> n x (T, B)
  dtype = inputs.u_world.dtype
  dt = jnp.broadcast_to(jnp.asarray(inputs.dt_s, dtype)[..., None], inputs.valid.shape)
  dtp = jnp.where(inputs.predict & inputs.valid, dt, 0.0).T
  n_feet = inputs.trust.shape[-1]
  pair = lambda a: [tcomp(a[:, :, leg]) for leg in range(n_feet)]
  return dict(
    dtp=dtp,
    do=(inputs.update & inputs.valid).T,
    u=tcomp(inputs.u_world),
    z_pos=pair(inputs.z_pos),
    z_vel=pair(inputs.z_vel),
    u_foot=[[None] * 3 for _ in range(n_feet)] if inputs.u_foot is None else pair(inputs.u_foot),
    trust=tcomp(inputs.trust),
    z_height=tcomp(inputs.z_height),
  )


def _init_to_bl(init, B):
  """Per-axis (x (3, S), P (3, S, S)), shared by the batch or (B, 3, S[, S]), -> batch last."""
  x0, P0 = (jnp.asarray(a) for a in init)
  S = x0.shape[-1]
  x0 = jnp.broadcast_to(jnp.transpose(x0, (2, 1, 0)) if x0.ndim == 3 else x0.T[..., None], (S, 3, B))
  P0 = jnp.broadcast_to(jnp.moveaxis(P0, 0, -1) if P0.ndim == 4 else P0[..., None], (3, S, S, B))
  return x0, P0


def filter_trajectory_axes(
  params: FilterParams, inputs: Inputs, return_cov: bool = False, init=None, unroll: int = 1, remat: bool = False
) -> Estimates:
  """The literal per-axis form, :func:`filter_step` over one trajectory (``lax.scan``): what the
  batch-last path was derived from and is tested against (slower under ``vmap`` on CPU)."""
  x0, P0 = initial_state(params, inputs) if init is None else init
  xs = (
    jnp.broadcast_to(inputs.dt_s, inputs.valid.shape),
    inputs.valid,
    inputs.predict,
    inputs.update,
    inputs.u_world,
    inputs.z_pos,
    inputs.z_vel,
    inputs.trust,
    inputs.z_height,
    jnp.zeros_like(inputs.z_pos) if inputs.u_foot is None else inputs.u_foot,
  )

  def step(carry, inp):
    carry, (x, P, nis, dof, ll) = filter_step(params, carry, StepInput(*inp))
    return carry, (x, P if return_cov else None, nis, dof, ll)

  if remat:
    step = jax.checkpoint(step)

  _, (x, P, nis, dof, ll) = jax.lax.scan(step, (x0, P0), xs, unroll=unroll)
  return Estimates(x=axes_to_state(x), P_axes=P, nis=nis, nis_dof=dof, loglik=ll)


def filter_trajectory(
  params: FilterParams, inputs: Inputs, return_cov: bool = False, init=None, unroll: int = 1, remat: bool = False
) -> Estimates:
  """The filter over one trajectory's :class:`Inputs` (no batch axis): ``lax.scan`` over time.

  ``init``: (x (3, 2 + N), P (3, 2 + N, 2 + N)) per axis instead of :func:`initial_state`. ``remat``
  recomputes each step in the backward pass (``jax.checkpoint``): gradients through a long scan
  then store only the carry per step."""
  one = jax.tree_util.tree_map(lambda a: a[None], inputs)
  est = filter_inputs(params, one, return_cov=return_cov, unroll=unroll, remat=remat, init=init)
  return jax.tree_util.tree_map(lambda a: a[0], est)


def filter_inputs(
  params: FilterParams, inputs: Inputs, return_cov: bool = False, unroll: int = 1, remat: bool = False, init=None
) -> Estimates:
  """The filter over a padded batch of :class:`Inputs` (leading B): one ``lax.scan`` over time
  of the batch-last step (:func:`_bl_step`). ``init``: per-axis (x (3, S), P (3, S, S)) shared
  by the batch, or (B, 3, S), (B, 3, S, S), S = 2 + N.

  ``remat`` (for gradients, as :mod:`estimator.tune` takes them) runs ``vmap`` of the literal
  per-axis step instead: through the backward pass the batch-last step was 1.6x slower at the
  small batches tuning uses (16 x 4000 steps; equal at 128) and compiled slower."""
  if remat:
    f = lambda i, x0, P0: filter_trajectory_axes(
      params, i, return_cov, None if x0 is None else (x0, P0), unroll, remat=True
    )
    x0, P0 = (None, None) if init is None else (jnp.asarray(a) for a in init)
    per_traj = x0 is not None and x0.ndim == 3
    return jax.vmap(f, in_axes=(0, 0 if per_traj else None, 0 if per_traj else None))(inputs, x0, P0)
  tm = _inputs_to_bl(inputs)
  B = inputs.valid.shape[0]
  if init is None:
    x0, P0 = _initial_state_bl(
      params, [[c[0] for c in leg] for leg in tm["z_pos"]], [t[0] for t in tm["trust"]], inputs.u_world.dtype
    )
    groups, P0 = _XY_SHARED, jnp.stack([P0, P0])
  else:  # the axes may start apart: no sharing
    x0, P0 = _init_to_bl(init, B)
    groups = _PER_AXIS
  return _scan_bl(params, tm, x0, P0, groups, return_cov, unroll, remat)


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


def _bl_from_sensors(params: FilterParams, b, dt: float, dtype, robot=None, t0=0):
  """Sensors (B, T, ...) -> the time-major batch-last inputs (T, B) and initial state of
  :func:`_scan_bl`; ``t0``: the global index of the first step (for the decimation grid)."""
  s = _sensor_components(b, dtype)
  T = s["mask"].shape[-1]
  on_grid = ((t0 + jnp.arange(T)) % params.decimation) == 0
  m = _measurement(params, s, dt, dtype, None, on_grid, robot=robot)  # trust: counted in the scan
  m.update(contact=s["contact"], force=s["force"])
  # computed in the sensors' (B, T) layout (contiguous reads), then each component transposed
  m = jax.tree_util.tree_map(lambda a: a.T, m)
  tm = dict(
    dtp=jnp.where(m["predict"], jnp.asarray(dt, dtype), jnp.zeros((), dtype)),
    do=m["update"],
    u=m["u"],
    z_pos=m["z_pos"],
    z_vel=m["z_vel"],
    u_foot=[[f[0], f[1], None] for f in m["u_foot"]],  # z: 0 (the sphere rolls on x, y)
    trust=None,
    contact=m["contact"],
    force=m["force"],
    z_height=None,
  )  # None: h
  steps0 = [jnp.where(c[0] > 0.5, 10**7, 0) for c in m["contact"]]  # in contact from the start
  trust0 = [_trust(params, c[0], f[0], n, dt, dtype) for c, f, n in zip(m["contact"], m["force"], steps0)]
  x0, P0 = _initial_state_bl(params, [[c[0] for c in leg] for leg in m["z_pos"]], trust0, dtype)
  return tm, x0, P0


def _chunk_steps(B: int) -> int:
  """Time steps per chunk of :func:`_scan_chunked` for B trajectories: a chunk's (K, C, B)
  inputs of ~16 k trajectory-steps (1.6 MB for the biped) stay in L2 / L3 cache."""
  return max(16, min(256, 16384 // B))


@functools.partial(jax.jit, static_argnames=("meta_dt", "return_cov", "dtype", "unroll", "robot"))
def _run(params, batch_arrays, meta_dt, return_cov, dtype, unroll, robot):
  p = params.astype(dtype)
  B = batch_arrays["mask"].shape[0]
  if B > _SLAB_MAX_B:
    return _scan_chunked(p, batch_arrays, meta_dt, dtype, robot, return_cov, unroll, _chunk_steps(B))
  b = SensorBatch(**batch_arrays, meta={"dt_s": meta_dt})
  tm, x0, P0 = _bl_from_sensors(p, b, meta_dt, dtype, robot)
  return _scan_bl(p, tm, x0, jnp.stack([P0, P0]), _XY_SHARED, return_cov, unroll, direct_out=True, dt_s=meta_dt)


SENSOR_FIELDS = ("imu_quat", "gyro", "acc", "q", "qd", "contact", "contact_force", "joint_fresh", "mask")


def sensor_arrays(batch) -> dict:
  """The sensor fields of a Batch as a dict (what :func:`run_filter` jits over)."""
  return {k: getattr(batch, k) for k in SENSOR_FIELDS}


def batch_robot(batch) -> robot_lib.Robot:
  """The robot of a Batch: :func:`estimator.robot.from_meta` of its ``meta`` (the biped when the
  log carries no robot file)."""
  return robot_lib.from_meta(getattr(batch, "meta", None))


def check_robot(robot: robot_lib.Robot, n_joints: int, n_feet: int) -> None:
  """Raises ValueError naming the field when the sensors do not fit the robot."""
  if n_joints != robot.n_joints:
    raise ValueError(f"q has {n_joints} joint columns; robot {robot.name!r} has {robot.n_joints}: {robot.joint_names}")
  if n_feet != robot.n_feet:
    raise ValueError(f"contact has {n_feet} feet; robot {robot.name!r} has {robot.n_feet}: {robot.foot_names}")


def check_orientation(batch) -> None:
  """Raises ValueError when the batch has no orientation stream and none was estimated (its
  ``imu_quat`` is NaN): :func:`estimator.attitude.fill_orientation` makes one from gyro + acc."""
  meta = getattr(batch, "meta", None) or {}
  if meta.get("has_orientation", True) is False and meta.get("orientation_source") in (None, "stream"):
    raise ValueError(
      "imu_quat: the log has no orientation stream; estimate one first: estimator.attitude.fill_orientation(batch)"
    )


def batch_dt(batch) -> float:
  meta = getattr(batch, "meta", None) or {}
  return float(meta.get("dt_s", meta.get("dt", DEFAULT_DT_S)))


def run_filter(
  params: FilterParams,
  batch,
  dtype=jnp.float32,
  return_cov: bool = False,
  unroll: int = 1,
  shard: bool | None = None,
  robot: robot_lib.Robot | None = None,
) -> Estimates:
  """The filter (:func:`_scan_bl`, jitted) over a padded Batch (B, T, ...); pure in its arrays.

  ``robot`` (static): the legs' kinematics, default :func:`batch_robot` (the dataset's robot file,
  or the biped); q (B, T, J) and contact (B, T, N) must fit it.

  float64 needs ``with jax.enable_x64(True):`` around the call (and the params).
  ``shard`` (default: when there are several devices) splits the batch over ``jax.devices()``
  (trajectories are independent: no communication); B is padded to a multiple of the device
  count (times ``_LANES`` above ``_SLAB_MAX_B`` trajectories) with masked copies, which are
  dropped from the result.
  """
  dtype = jnp.dtype(dtype)
  if dtype == jnp.float64 and not jax.config.jax_enable_x64:
    raise ValueError("run_filter(dtype=float64) needs 64-bit JAX: call it inside `with jax.enable_x64(True):`")
  check_orientation(batch)
  robot = robot or batch_robot(batch)
  arrays = sensor_arrays(batch)
  check_robot(robot, int(np.shape(arrays["q"])[-1]), int(np.shape(arrays["contact"])[-1]))
  devices = jax.devices()
  if shard is None:
    shard = len(devices) > 1
  n_dev = len(devices) if shard else 1
  B = int(np.shape(arrays["mask"])[0])
  # B per device padded to a multiple of _LANES (masked copies, dropped from the result): the
  # batch-last kernels then run the same vector loops whatever B is, so the numbers do not
  # depend on B or on the sharding (measured: XLA CPU always lets LLVM contract a*b+c into an
  # FMA, and e.g. B = 9 and B = 16 rounded differently in the last bit).
  pad = (-B) % (n_dev * (_LANES if B > _SLAB_MAX_B else 1))  # small B: the fixed cost rules
  if pad:
    arrays = {k: np.concatenate([np.asarray(v), np.repeat(np.asarray(v)[-1:], pad, 0)]) for k, v in arrays.items()}
    arrays["mask"][B:] = False
  if n_dev > 1:
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    arrays = jax.device_put(arrays, spec)
  est = _run(params, arrays, batch_dt(batch), return_cov, dtype, unroll, robot)
  return jax.tree_util.tree_map(lambda a: a[:B], est) if pad else est


def lower_run_filter(
  params: FilterParams, batch, dtype=jnp.float32, return_cov: bool = False, unroll: int = 1, robot=None
) -> jax.stages.Lowered:
  """:func:`run_filter`'s one-device program for ``batch``, lowered (``.compile().as_text()``
  gives the optimised XLA program, e.g. to check that two trees compile to the same kernels)."""
  robot = robot or batch_robot(batch)
  return _run.lower(params, sensor_arrays(batch), batch_dt(batch), return_cov, jnp.dtype(dtype), unroll, robot)


PRESETS = {"report": report_defaults, "cheetah": cheetah_defaults}


def params_to_dict(params: FilterParams) -> dict:
  """JSON-able dict of every field (floats, plus the static ones)."""
  out = {
    k: float(np.asarray(getattr(params, k)))
    for k in FilterParams.__dataclass_fields__
    if k not in ("decimation", "decimation_mode", "joseph")
  }
  out.update(decimation=int(params.decimation), decimation_mode=str(params.decimation_mode), joseph=bool(params.joseph))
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
    raise ValueError(f"unknown filter parameter(s) {unknown}; valid: {sorted(FilterParams.__dataclass_fields__)}")
  return PRESETS[base](**d)
