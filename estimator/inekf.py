"""The contact-aided right-invariant EKF (Hartley, Ghaffari, Eustice, Grizzle, IJRR 2020) for N feet,
batched and differentiable: ``jit(vmap(lax.scan))`` over a padded batch, as :mod:`estimator.filter`.

State: ``X = (R, v, p, d_1, ..., d_N)`` in the matrix Lie group SE_{2+N}(3) (orientation world<-base,
velocity and position of the base (IMU) origin in the world, world positions of the feet in
contact), optionally with the IMU biases ``theta = (b_g, b_a)`` beside it (the paper's "imperfect
IEKF": biases are not part of the group, so the error dynamics are no longer exactly autonomous;
``bias=True``). Error: right-invariant, ``X_true = exp(xi) X_est``, ``xi = (phi, v, p, d_1..d_N)``
in R^(9+3N) (+ 6 bias components, additive: ``theta_true = theta_est + zeta``).

Unlike the report's filter (:mod:`estimator.filter`), which needs an orientation handed in and is
linear in the world frame, this filter estimates the orientation jointly from the gyro, and its
error dynamics do not depend on the state estimate (without biases), so linearisation does not
corrupt its consistency.

**Fixed-size contact slots.** The paper augments the state when a foot touches down and
marginalises the foot when it lifts off. Here every foot has a slot all the time and an ``active``
flag. A slot that is not in the state is left dormant: nothing measures it, no noise drives it
and nothing couples it into the other states' dynamics (its rows of the process noise, of the bias
Jacobian and of the roll term are masked), so the active states' joint covariance is exactly the
paper's variable-size, marginalised one; a touch-down overwrites the slot's rows and columns.
``tests/test_estimator_inekf.py`` checks this against a NumPy reference that really grows and
shrinks its matrices. Per step, in this order:

1. lift-off (``active & !contact``): the slot leaves the state (marginalised: left dormant);
2. update with the feet that were already in the state and are still in contact (and, with
   ``leg_velocity``, every foot in contact's velocity rows);
3. touch-down (``contact & !active``): augment, ``d_i = p + R h_i`` with
   ``P[d_i, :] = P[p, :]``, ``P[d_i, d_i] = P[p, p] + R C_i R^T`` (the right-invariant error of
   the new point is the position's, plus the kinematic noise); no update from a new foot;
   skipped (``lax.cond``) at a sample where no trajectory of the batch-last group touches down;
4. output the posterior at this sample;
5. propagate to the next sample with this sample's IMU reading (held over the step).

**Propagation, exact discretisation.** With the body rate ``w = w_imu - b_g`` and specific force
``a = a_imu - b_a`` held over ``dt``: ``R+ = R Exp(w dt)``, ``v+ = v + R G1(w dt) a dt + g dt``,
``p+ = p + v dt + R G2(w dt) a dt^2 + g dt^2 / 2`` with the SO(3) series ``G1`` (the left
Jacobian) and ``G2`` (Hartley 2020, eq. (49)-(51)); the contact points do not move (the rolling
foot below). The error's state-transition matrix is ``Phi = expm(A dt)`` with A frozen at the
prior: without biases A is nilpotent and constant (``A[v, phi] = g^``, ``A[p, v] = I``), so
``Phi = I + A dt + A^2 dt^2 / 2`` is exact; with biases A's bias columns ``-Ad_X [I; 0]``,
``-Ad_X [0; I]`` are frozen at the prior (their exact integral over a rotating step would need the
state inside the step; the error is O(dt^2), and the reference C++ implementation uses
``I + A dt`` for all of Phi). Process noise: ``Q_d = Phi Ad_X Q Ad_X^T Phi^T dt`` (the paper's
and the reference implementation's approximation), with isotropic gyro, accelerometer, contact
and bias-walk densities, for which ``Ad_X Q Ad_X^T`` needs no rotation at all (R R^T = I):
``q_gyro S S^T + diag(0, q_acc I, 0, q_contact I, q_bg I, q_ba I)``, ``S = (I, v^, p^, d_i^)``.

**Leg-kinematics update** (right-invariant observation ``Y = X^-1 b + V``): for a foot in contact
with kinematic position ``h_i = fk(q)`` in the base frame, the innovation is
``z = R h_i - (d_i - p)`` (world), ``H = [0, 0, -I, ..., I (slot i), ...]`` and
``N = R J Sigma_q J^T R^T + r_kin I`` (encoder noise mapped through the leg Jacobian, plus an
isotropic term for what the kinematics do not model: foot size, compliance). The feet's blocks are
independent, so they are applied one after another in the tangent space (the increments add up
before the single retraction ``X+ = exp(delta) X``): exactly the paper's joint update for the
stacked rows, with a 3x3 solve per foot instead of a (3k)x(3k) one. ``P+ = P - K S K^T``.

**Leg-odometry velocity rows** (``leg_velocity=True``; off by default, the paper has none): each
foot in contact also measures the base velocity in the body frame, ``R^T v = -(w x h_i) - J_i qd
+ R^T roll_i`` (the foot at rest, or rolling), the velocity rows of the report's KF. This is a
right-invariant observation ``Y = X^-1 b`` like the feet's: innovation ``z = R y - v``,
``H = [0, I, 0, ...]``, noise ``leg_vel_var * w_i I`` with ``w_i`` the contact-force trust factor
(isotropic, so no rotation); applied after the feet's rows in the same sequential tangent-space
update. Their correlation with the feet's rows (both from the same encoders) is neglected, as in
the KF; with bias states the rows use the bias-corrected gyro but no bias columns in H.

**Rolling feet** (``roll_radius_m = r > 0``, as :mod:`estimator.filter`): a spherical foot that
rolls has a moving centre, ``d_i' = (R w_shank) x (r e_z)``; the contact point is propagated with
that known velocity (at the estimated tilt; its O(r w dtilt) Jacobian is neglected).
``r = 0`` is the paper's model.

**Initial state**: orientation from the log's orientation stream at the first sample when it has
one, else the accelerometer's tilt with yaw 0 (``init_quat_source``); velocity 0; position
``(0, 0, z0)`` with ``z0`` putting the stance feet's centres at ``foot_height_m``; the feet in contact
at the first sample augmented as at a touch-down.

Units: noise densities are continuous-time (per second), like the IMU datasheet figures squared
(e.g. gyro ``(rad/s)^2/Hz``); ``encoder_var`` is per sample (rad^2).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from estimator import attitude
from estimator import filter as kf
from estimator import robot as robot_lib
from toolkit import rotations

G_WORLD = kf.G_WORLD
_SMALL = 1e-2  # |phi| below which the SO(3) series are evaluated as Taylor polynomials


@flax.struct.dataclass
class InEKFParams:
  """InEKF noise and initial-state parameters, a pytree (float leaves differentiable, the rest static)."""

  gyro_var: jax.Array  # (rad/s)^2/Hz, gyro white-noise density squared
  acc_var: jax.Array  # (m/s^2)^2/Hz, accelerometer white-noise density squared
  gyro_bias_walk: jax.Array  # (rad/s)^2/s, gyro bias random walk (bias=True)
  acc_bias_walk: jax.Array  # (m/s^2)^2/s, accelerometer bias random walk (bias=True)
  contact_var: jax.Array  # m^2/s, contact point random walk (slip), base frame, isotropic
  encoder_var: jax.Array  # rad^2 (or m^2 for slides), joint position noise per sample
  kin_var: jax.Array  # m^2, isotropic foot-position noise beside the encoders (model error)
  foot_height_m: jax.Array  # height of the stance feet's kinematic points (initial height)
  roll_radius_m: jax.Array  # rolling foot-sphere radius (0: fixed contact points, the paper's model)
  force_full_n: jax.Array  # contact force at full trust, N (0: off, binary contacts as in the paper)
  trust_scale: jax.Array  # a foot's kinematic covariance x (1 + (1 - trust) * trust_scale)
  p0_rot: jax.Array  # rad^2, initial orientation variance (per axis)
  p0_vel: jax.Array  # (m/s)^2
  p0_pos: jax.Array  # m^2
  p0_gyro_bias: jax.Array  # (rad/s)^2
  p0_acc_bias: jax.Array  # (m/s^2)^2
  leg_vel_var: jax.Array  # (m/s)^2, isotropic noise of each stance foot's leg-odometry velocity (leg_velocity=True)
  bias: bool = flax.struct.field(pytree_node=False, default=False)
  leg_velocity: bool = flax.struct.field(pytree_node=False, default=False)  # leg-odometry velocity rows (off: paper)

  def astype(self, dtype) -> InEKFParams:
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype), self)


FLOAT_FIELDS = (
  "gyro_var",
  "acc_var",
  "gyro_bias_walk",
  "acc_bias_walk",
  "contact_var",
  "encoder_var",
  "kin_var",
  "foot_height_m",
  "roll_radius_m",
  "force_full_n",
  "trust_scale",
  "p0_rot",
  "p0_vel",
  "p0_pos",
  "p0_gyro_bias",
  "p0_acc_bias",
  "leg_vel_var",
)
STATIC_FIELDS = ("bias", "leg_velocity")


def default_params(**overrides) -> InEKFParams:
  """Consumer MEMS IMU and 14-bit encoders (the biped recorder's :class:`mjx_envs.biped.sensors.NoiseConfig`
  figures, with margin): gyro 2.4e-4 rad/s/sqrt(Hz) -> 1e-7 (rad/s)^2/Hz ≈ (3.2e-4)^2, accelerometer
  1.5e-3 m/s^2/sqrt(Hz) -> 1e-5 ≈ (3.2e-3)^2 (walking vibration), bias walks 4e-5 and 3e-4 per
  sqrt(s) squared, encoders (1e-3 rad)^2 (backlash beside the encoder's 1e-4), contact slip
  1e-4 m^2/s, 1 mm of kinematic model error; initial tilt ±0.05 rad, velocity ±0.1 m/s."""
  kw = dict(
    gyro_var=1e-7,
    acc_var=1e-5,
    gyro_bias_walk=1.6e-9,
    acc_bias_walk=9e-8,
    contact_var=1e-4,
    encoder_var=1e-6,
    kin_var=1e-6,
    foot_height_m=0.03,
    roll_radius_m=0.0,
    force_full_n=0.0,
    trust_scale=1e4,
    p0_rot=2.5e-3,
    p0_vel=1e-2,
    p0_pos=1e-6,
    p0_gyro_bias=2.5e-5,
    p0_acc_bias=1e-3,
    leg_vel_var=1e-2,
  )
  static = {k: bool(overrides.pop(k, False)) for k in STATIC_FIELDS}
  kw.update(overrides)
  unknown = sorted(set(kw) - set(FLOAT_FIELDS))
  if unknown:
    raise ValueError(f"unknown InEKF parameter(s) {unknown}; valid: {sorted(FLOAT_FIELDS + STATIC_FIELDS)}")
  return InEKFParams(**{k: np.float32(v) for k, v in kw.items()}, **static)


PRESETS = {"default": default_params}


def params_to_dict(params: InEKFParams) -> dict:
  out = {k: float(np.asarray(getattr(params, k))) for k in FLOAT_FIELDS}
  for k in STATIC_FIELDS:
    out[k] = bool(getattr(params, k))
  out["filter"] = "inekf"
  return out


def params_from_dict(d: dict) -> InEKFParams:
  """Inverse of :func:`params_to_dict` (any subset of fields; the rest from :func:`default_params`)."""
  d = {k: v for k, v in d.items() if k not in ("filter", "base")}
  return default_params(**d)


# ---- SO(3) / SE_K(3), batch-last --------------------------------------------------------------------
#
# Every array of the step carries the batch as its *trailing* axis ("..."): vectors (3, ...),
# matrices (m, n, ...), P (D, D, ...). Products are broadcast multiplies and sums over the
# contracted axis, so each kernel is a vector loop over the batch (under ``vmap`` the batch is the
# leading axis and XLA CPU runs the per-trajectory 15x15 algebra as strided tiny loops and batched
# dots, measured 2-4x slower).


def _eye(n: int, like):
  """I_n broadcastable against (n, n, ...) arrays shaped like ``like``'s trailing axes."""
  return jnp.eye(n, dtype=like.dtype).reshape((n, n) + (1,) * (like.ndim - 1))


def tr(a):
  """Transpose of the leading two (matrix) axes."""
  return jnp.swapaxes(a, 0, 1)


def mm(a, b):
  """(m, k, ...) @ (k, n, ...) -> (m, n, ...), the k terms summed one by one (elementwise
  kernels only: XLA CPU's reductions over a non-minor axis were the slowest part of the update)."""
  out = a[:, 0, None] * b[None, 0]
  for j in range(1, a.shape[1]):
    out = out + a[:, j, None] * b[None, j]
  return out


def mv(a, x):
  """(m, k, ...) @ (k, ...) -> (m, ...)."""
  out = a[:, 0] * x[None, 0]
  for j in range(1, a.shape[1]):
    out = out + a[:, j] * x[None, j]
  return out


def skew(w):
  """(3, ...) -> (3, 3, ...) with mv(skew(a), b) = a x b."""
  z = jnp.zeros_like(w[0])
  return jnp.stack([jnp.stack([z, -w[2], w[1]]), jnp.stack([w[2], z, -w[0]]), jnp.stack([-w[1], w[0], z])])


def _gx(Y):
  """skew(G_WORLD) @ Y for (3, ...) Y: gravity along z only, (-g_z Y_1, g_z Y_0, 0)."""
  gz = G_WORLD[2]
  return jnp.stack([-gz * Y[1], gz * Y[0], jnp.zeros_like(Y[0])])


def _series(phi):
  """Coefficients (a1, a2, a3, a4) of Exp = I + a1 W + a2 W^2, G1 = I + a2 W + a3 W^2 and
  G2 = I/2 + a3 W + a4 W^2 (W = phi^): a1 = sin t/t, a2 = (1 - cos t)/t^2, a3 = (t - sin t)/t^3,
  a4 = (t^2 + 2 cos t - 2)/(2 t^4); Taylor polynomials below |phi| = _SMALL (float32-exact there,
  and differentiable at 0)."""
  t2 = jnp.sum(phi * phi, 0)
  small = t2 < _SMALL**2
  t2s = jnp.where(small, jnp.ones_like(t2), t2)  # safe branch for the closed forms
  t = jnp.sqrt(t2s)
  s, c = jnp.sin(t), jnp.cos(t)
  closed = (s / t, (1 - c) / t2s, (t - s) / (t2s * t), (t2s + 2 * c - 2) / (2 * t2s * t2s))
  x = jnp.where(small, t2, 0.0)
  taylor = (
    1 - x / 6 * (1 - x / 20 * (1 - x / 42)),
    0.5 - x / 24 * (1 - x / 30 * (1 - x / 56)),
    1 / 6 - x / 120 * (1 - x / 42 * (1 - x / 72)),
    1 / 24 - x / 720 * (1 - x / 56 * (1 - x / 90)),
  )
  return tuple(jnp.where(small, a, b) for a, b in zip(taylor, closed))


def so3_exp_gammas(phi):
  """Exp(phi), G1(phi) (the left Jacobian) and G2(phi) of phi (3, ...), each (3, 3, ...)."""
  a1, a2, a3, a4 = _series(phi)
  W = skew(phi)
  W2 = mm(W, W)
  eye = _eye(3, phi)
  return eye + a1 * W + a2 * W2, eye + a2 * W + a3 * W2, 0.5 * eye + a3 * W + a4 * W2


def _inv3_sym(S):
  """Inverse and determinant of symmetric 3x3 matrices (3, 3, ...) by the adjugate."""
  a, b, c = S[0, 0], S[0, 1], S[0, 2]
  d, e, f = S[1, 1], S[1, 2], S[2, 2]
  A = d * f - e * e
  B = c * e - b * f
  C = b * e - c * d
  D = a * f - c * c
  E = b * c - a * e
  F = a * d - b * b
  det = a * A + b * B + c * C
  adj = jnp.stack([jnp.stack([A, B, C]), jnp.stack([B, D, E]), jnp.stack([C, E, F])])
  return adj / det, det


# ---- inputs ---------------------------------------------------------------------------------------


class InEKFInputs(NamedTuple):
  """Per-step inputs of one trajectory (a batch adds a leading B), computed before the scan.

  dt_s: () s. valid: (T,) bool (False: padding, state unchanged). gyro, acc: (T, 3) body frame
  (rad/s; specific force m/s^2). foot: (T, N, 3) kinematic foot points in the base frame, m.
  foot_cov: (T, N, 3, 3) their covariance in the base frame (J Sigma_q J^T + r_kin I), m^2.
  contact: (T, N) bool. shank_rate: (T, N, 3) angular velocity of each foot link, base frame
  (gyro + joint rates), rad/s, for the rolling foot.
  """

  dt_s: jax.Array
  valid: jax.Array
  gyro: jax.Array
  acc: jax.Array
  foot: jax.Array
  foot_cov: jax.Array
  contact: jax.Array
  shank_rate: jax.Array
  foot_rate: jax.Array | None = None
  vel_scale: jax.Array | None = None


class InEKFEstimates(NamedTuple):
  """Filter output per step (a batch adds a leading B).

  x: (T, 6 + 3N) base position, velocity and feet (world; a foot not in the state: its kinematic
    point ``p + R h``), the layout of :class:`estimator.filter.Estimates`.
  quat: (T, 4) wxyz world<-base, the filter's orientation.
  bias: (T, 6) gyro and accelerometer bias estimates (zeros without ``bias``).
  active: (T, N) bool, feet in the state.
  P_base: (T, 9, 9) covariance of (phi, v, p) in the right-invariant error, or None.
  var: (T, D) the diagonal of the full covariance (D = 9 + 3N (+ 6); 1 for a slot not in the
    state), or None.
  nis, nis_dof, loglik: (T,) of the kinematic innovations (as the KF).
  """

  x: jax.Array
  quat: jax.Array
  bias: jax.Array
  active: jax.Array
  P_base: jax.Array | None
  var: jax.Array | None
  nis: jax.Array
  nis_dof: jax.Array
  loglik: jax.Array


def contact_trust_factor(params: InEKFParams, force):
  """(..., N) multiplier of each foot's kinematic covariance from its normal force: trust
  ``w = clip(force / force_full_n, 0, 1)`` (1 when ``force_full_n`` is 0), factor
  ``1 + (1 - w) trust_scale`` -- the KF's contact-force ramp (:mod:`estimator.filter`), so that a foot
  whose force fades at lift-off (and may slip) is distrusted before its flag drops."""
  ffn = params.force_full_n
  w = jnp.where(ffn > 0, jnp.clip(force / jnp.maximum(ffn, 1e-12), 0.0, 1.0), 1.0)
  return 1.0 + (1.0 - w) * params.trust_scale


def make_inputs(params: InEKFParams, batch, dtype=jnp.float32, robot=None) -> InEKFInputs:
  """Kinematics for every step at once: foot points, their Jacobian-mapped encoder covariance and
  the foot links' rates. ``batch``: the :class:`estimator.data.Batch` sensor fields, (B, T, ...)
  or (T, ...)."""
  robot = robot or kf.batch_robot(batch)
  kf.check_robot(robot, int(np.shape(batch.q)[-1]), int(np.shape(batch.contact)[-1]))
  q = jnp.asarray(batch.q, dtype)
  qd = jnp.asarray(batch.qd, dtype)
  gyro = jnp.asarray(batch.gyro, dtype)
  J = robot_lib.foot_jacobian_body(q, robot, xp=jnp)  # (..., N, 3, J)
  foot = robot_lib.foot_pos_body(q, robot, xp=jnp)
  qs = [q[..., j] for j in range(robot.n_joints)]
  qds = [qd[..., j] for j in range(robot.n_joints)]
  _, _, w_rel = robot_lib.foot_pos_vel_components(jnp, qs, qds, robot, omega=True)
  like = q[..., 0]
  w_rel = jnp.stack(
    [robot_lib.stack_components(jnp, robot_lib.materialize(jnp, w), like) for w in w_rel], axis=-2
  )  # (..., N, 3)
  p = params.astype(dtype)
  cov = p.encoder_var * jnp.einsum("...ij,...kj->...ik", J, J) + p.kin_var * jnp.eye(3, dtype=dtype)
  trust = contact_trust_factor(p, jnp.asarray(batch.contact_force, dtype))
  cov = cov * trust[..., None, None]
  mask = jnp.asarray(batch.mask, bool)
  return InEKFInputs(
    dt_s=jnp.full(mask.shape[:-1], kf.batch_dt(batch), dtype),
    valid=mask,
    gyro=gyro,
    acc=jnp.asarray(batch.acc, dtype),
    foot=foot,
    foot_cov=cov,
    contact=jnp.asarray(batch.contact, dtype) > 0.5,
    shank_rate=gyro[..., None, :] + w_rel,
    foot_rate=jnp.einsum("...nij,...j->...ni", J, qd) if params.leg_velocity else None,
    vel_scale=trust if params.leg_velocity else None,
  )


# ---- the step (batch-last) ------------------------------------------------------------------------


class State(NamedTuple):
  """Filter state, batch-last: R (3, 3, B), v, p (3, B), d (N, 3, B), theta (6, B) (b_g, b_a),
  P (D, D, B), active (N, B) bool."""

  R: jax.Array
  v: jax.Array
  p: jax.Array
  d: jax.Array
  theta: jax.Array
  P: jax.Array
  active: jax.Array


def dims(n_feet: int, bias: bool) -> int:
  return 9 + 3 * n_feet + (6 if bias else 0)


def _slot(i: int) -> slice:
  return slice(9 + 3 * i, 12 + 3 * i)


def _augment(st: State, new, h, C):
  """Touch-down of the feet in ``new`` (N, B): d_i = p + R h_i; slot i's rows and columns of P
  copied from p's (so the new-new blocks are P_pp), plus R C_i R^T on its diagonal block."""
  R, P = st.R, st.P
  n = new.shape[0]
  d = jnp.stack([jnp.where(new[i], st.p + mv(R, h[i]), st.d[i]) for i in range(n)])
  rows = [P[0:9]] + [jnp.where(new[i], P[6:9], P[_slot(i)]) for i in range(n)] + [P[9 + 3 * n :]]
  P = jnp.concatenate(rows, 0)
  cols = [P[:, 0:9]] + [jnp.where(new[i], P[:, 6:9], P[:, _slot(i)]) for i in range(n)] + [P[:, 9 + 3 * n :]]
  P = jnp.concatenate(cols, 1)
  D = P.shape[0]
  lead = ((0, 0),) * (P.ndim - 2)
  for i in range(n):  # R C_i R^T added as a padded block (1.06x faster than P.at[slot, slot].add)
    lo = 9 + 3 * i
    blk = jnp.where(new[i], mm(mm(R, C[i]), tr(R)), 0.0)
    P = P + jnp.pad(blk, ((lo, D - lo - 3), (lo, D - lo - 3)) + lead)
  return st._replace(d=d, P=P, active=st.active | new)


def _leg_velocity_world(params: InEKFParams, st: State, gyro, h, foot_rate, shank_rate):
  """(N, 3, B) each foot's leg-odometry base velocity in the world, ``R (-(w x h_i) - J_i qd) + roll_i``
  (the foot at rest; ``roll_i`` the rolling sphere's centre velocity, as in :func:`_propagate`)."""
  R = st.R
  w = gyro - st.theta[:3]
  out = []
  for i in range(h.shape[0]):
    wxh = jnp.stack([w[1] * h[i][2] - w[2] * h[i][1], w[2] * h[i][0] - w[0] * h[i][2], w[0] * h[i][1] - w[1] * h[i][0]])
    ws = mv(R, shank_rate[i] - st.theta[:3])
    roll = params.roll_radius_m * jnp.stack([ws[1], -ws[0], jnp.zeros_like(ws[0])])
    out.append(roll - mv(R, wxh + foot_rate[i]))
  return jnp.stack(out)


def _rows(P, delta, nis, ll, y, PHt, S, u):
  """One 3-row update in the tangent space: innovation ``y`` (3, B), ``P H^T`` (D, 3, B), its
  innovation covariance ``S`` (3, 3, B); ``u`` (B,) masks it (zero gain, no NIS or likelihood) where
  the rows are not used. Returns the new P, the accumulated correction, NIS and log-likelihood."""
  S = 0.5 * (S + tr(S))
  Sinv, det = _inv3_sym(S)
  K = mm(PHt, Sinv * u.astype(P.dtype))
  # materialise the gain: fused into the (D, D) downdate below, XLA recomputes it per element
  K, y, PHt = jax.lax.optimization_barrier((K, y, PHt))
  delta = delta + mv(K, y)
  P = P - mm(K, tr(PHt))
  q = jnp.sum(y * mv(Sinv, y), 0)
  nis = nis + jnp.where(u, q, 0.0)
  ll = ll + jnp.where(u, -0.5 * (q + jnp.log(jnp.abs(det)) + 3 * np.log(2 * np.pi)), 0.0)
  return P, delta, nis, ll


def _update(st: State, use, h, C, vel=None):
  """Sequential per-foot updates (tangent space), one retraction. Returns state, nis, dof, loglik.
  ``vel``: (feet used (N, B), their world velocity measurements (N, 3, B), isotropic variances (N, B)) for
  the leg-odometry rows ``z = v_meas - v``, ``H = [0, I, 0, ...]`` (a right-invariant observation of
  the body-frame velocity, as the feet's; its noise ``var I`` needs no rotation), or None."""
  R, P = st.R, st.P
  D = P.shape[0]
  n = use.shape[0]
  dtype = P.dtype
  lead = P.shape[2:]
  delta = jnp.zeros((D,) + lead, dtype)
  nis = jnp.zeros(lead, dtype)
  ll = jnp.zeros(lead, dtype)
  for i in range(n):
    sl = _slot(i)
    z = mv(R, h[i]) - (st.d[i] - st.p)  # world-frame innovation at the prior
    y = z - (delta[sl] - delta[6:9])
    PHt = P[:, sl] - P[:, 6:9]  # (D, 3, B)
    S = PHt[sl] - PHt[6:9] + mm(mm(R, C[i]), tr(R))
    P, delta, nis, ll = _rows(P, delta, nis, ll, y, PHt, S, use[i])
  dof = 3 * jnp.sum(use, 0).astype(dtype)
  if vel is not None:
    vuse, vz, vvar = vel
    for i in range(n):
      y = vz[i] - st.v - delta[3:6]
      PHt = P[:, 3:6]
      S = PHt[3:6] + vvar[i] * _eye(3, y)
      P, delta, nis, ll = _rows(P, delta, nis, ll, y, PHt, S, vuse[i])
    dof = dof + 3 * jnp.sum(vuse, 0).astype(dtype)
  # retraction X+ = exp(delta) X (SE_{2+N}(3) exponential: Exp(phi) and its left Jacobian G1)
  E, G1, _ = so3_exp_gammas(delta[0:3])
  st = st._replace(
    R=mm(E, R),
    v=mv(E, st.v) + mv(G1, delta[3:6]),
    p=mv(E, st.p) + mv(G1, delta[6:9]),
    d=jnp.stack([mv(E, st.d[i]) + mv(G1, delta[_slot(i)]) for i in range(n)]),
    theta=st.theta + delta[9 + 3 * n :] if D > 9 + 3 * n else st.theta,
    P=P,
  )
  return st, nis, dof, ll


def _propagate(params: InEKFParams, st: State, gyro, acc, shank_rate, dt):
  """IMU propagation over dt: mean by the exact SO(3) series, P by Phi (P + M dt) Phi^T."""
  R, v, p, d, P = st.R, st.v, st.p, st.d, st.P
  dtype = P.dtype
  n = d.shape[0]
  lead = P.shape[2:]
  g = jnp.asarray(G_WORLD, dtype).reshape((3,) + (1,) * len(lead))
  w = gyro - st.theta[:3]
  a = acc - st.theta[3:]
  E, G1, G2 = so3_exp_gammas(w * dt)
  # rolling foot: the sphere centre moves at (R w_shank) x (r e_z) = r (w_y, -w_x, 0) in the world
  roll = []
  for i in range(n):
    ws = mv(R, shank_rate[i] - st.theta[:3])
    roll.append(jnp.where(st.active[i], params.roll_radius_m * jnp.stack([ws[1], -ws[0], jnp.zeros_like(ws[0])]), 0.0))
  new = st._replace(
    R=mm(R, E),
    v=v + mv(R, mv(G1, a)) * dt + g * dt,
    p=p + v * dt + mv(R, mv(G2, a)) * (dt * dt) + 0.5 * g * (dt * dt),
    d=d + jnp.stack(roll) * dt,
  )
  # M = Ad_X Q Ad_X^T for isotropic Q (no rotation needed): q_gyro S S^T + diag(...)
  act = st.active.astype(dtype)
  cs = [None, v, p] + [d[i] * act[i] for i in range(n)]
  zeros3 = jnp.zeros((3,) + lead, dtype)
  full3 = lambda val: jnp.broadcast_to(jnp.asarray(val, dtype), (3,) + lead)
  diag = [zeros3, full3(params.acc_var), zeros3] + [
    params.contact_var * jnp.broadcast_to(act[i], (3,) + lead) for i in range(n)
  ]
  if params.bias:
    diag += [full3(params.gyro_bias_walk), full3(params.acc_bias_walk)]
  diag = jnp.concatenate(diag, 0)
  D = P.shape[0]
  # S S^T block by block, S = (I, v^, p^, d_i^): I, -b^ and a^ beside the identity, and
  # a^ (b^)^T = (a . b) I - b a^T (20 operations a block instead of 45 for the 3x3 product)
  eye3 = _eye(3, v)

  def blk(a, b):
    if a is None:
      return eye3 + 0 * v[None] if b is None else -skew(b)
    if b is None:
      return skew(a)
    return jnp.sum(a * b, 0) * eye3 - b[:, None] * a[None, :]

  SS = jnp.concatenate([jnp.concatenate([blk(a, b) for b in cs], 1) for a in cs], 0)
  if params.bias:
    SS = jnp.pad(SS, ((0, 6), (0, 6)) + ((0, 0),) * len(lead))
  X = P + dt * (params.gyro_var * SS + _eye(D, diag) * diag[None])
  # Phi = expm(A dt), A frozen at the prior (exact without biases: A^3 = 0); applied as row and
  # column operations: Phi = I + (g^ dt at [v, phi], I dt at [p, v], g^ dt^2/2 at [p, phi]) + the
  # bias columns
  Phi_b = None
  if params.bias:
    k = 9 + 3 * n
    # B = -Ad_X restricted to the bias inputs: rows (phi, v, p, d_i), columns (b_g, b_a)
    zero = jnp.zeros((3, 3) + lead, dtype)
    Bg = [-R, -mm(skew(v), R), -mm(skew(p), R)] + [-mm(skew(d[i]), R) * act[i] for i in range(n)]
    Ba = [zero, -R, zero] + [zero] * n
    B = jnp.concatenate([jnp.concatenate([bg, ba], 1) for bg, ba in zip(Bg, Ba)], 0)  # (9 + 3N, 6, B)
    # integral_0^dt expm(A0 s) ds B = B dt + A0 B dt^2/2 + A0^2 B dt^3/6
    gB = _gx(B[0:3])
    Phi_b = jnp.concatenate(
      [
        B[0:3] * dt,
        B[3:6] * dt + gB * (dt * dt / 2),
        B[6:9] * dt + B[3:6] * (dt * dt / 2) + gB * (dt**3 / 6),
        B[9:] * dt,
      ]
    )

  def rows(Y):  # Phi @ Y
    gphi = _gx(Y[0:3])
    Yv = Y[3:6] + dt * gphi
    Yp = Y[6:9] + dt * Y[3:6] + (0.5 * dt * dt) * gphi
    if Phi_b is None:
      return jnp.concatenate([Y[0:3], Yv, Yp, Y[9:]], 0)
    top = jnp.concatenate([Y[0:3], Yv, Yp, Y[9:k]], 0) + mm(Phi_b, Y[k:])
    return jnp.concatenate([top, Y[k:]], 0)

  def cols(Y):  # Y @ Phi^T, on the column axis (no transposed copies of P)
    gz = G_WORLD[2]
    gphi = jnp.stack([-gz * Y[:, 1], gz * Y[:, 0], jnp.zeros_like(Y[:, 0])], 1)
    Yv = Y[:, 3:6] + dt * gphi
    Yp = Y[:, 6:9] + dt * Y[:, 3:6] + (0.5 * dt * dt) * gphi
    if Phi_b is None:
      return jnp.concatenate([Y[:, 0:3], Yv, Yp, Y[:, 9:]], 1)
    left = jnp.concatenate([Y[:, 0:3], Yv, Yp, Y[:, 9:k]], 1) + mm(Y[:, k:], tr(Phi_b))
    return jnp.concatenate([left, Y[:, k:]], 1)

  P = cols(rows(X))
  return new._replace(P=0.5 * (P + tr(P)))


def inekf_step(params: InEKFParams, st: State, inp):
  """One sample (batch-last): marginalise lift-offs, update, augment touch-downs, output, propagate.
  Returns (the prior for the next sample, (the posterior at this sample, nis, dof, loglik))."""
  valid, gyro, acc, foot, cov, contact, shank, dt = inp[:8]
  keep = st.active & contact
  # lift-off: the slot leaves the state. Its rows and columns are left as they are: a slot that is
  # not measured, not driven by noise and not coupled into the others' dynamics (its noise, bias
  # and roll terms are masked) does not change the other states' marginal, which is the paper's
  # marginalised covariance; a touch-down overwrites the slot's rows and columns (_augment).
  st1 = st._replace(active=keep)
  vel = None
  if params.leg_velocity:  # every foot in contact, the new ones too (the rows do not involve d_i)
    vel = (contact, _leg_velocity_world(params, st1, gyro, foot, inp[8], shank), params.leg_vel_var * inp[9])
  st1, nis, dof, ll = _update(st1, keep, foot, cov, vel)
  # touch-downs are rare: augment only at a sample where some trajectory of the (batch-last) group
  # has one (the same result; the whole step ran 2.2x faster in CPU time on the biped batch)
  new = contact & ~st1.active
  st1 = jax.lax.cond(jnp.any(new), lambda s: _augment(s, new, foot, cov), lambda s: s, st1)
  st2 = _propagate(params, st1, gyro, acc, shank, dt)
  pick = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(valid, x, y), a, b)
  zero = jnp.zeros_like(nis)
  return pick(st2, st), (
    pick(st1, st),
    jnp.where(valid, nis, zero),
    jnp.where(valid, dof, zero),
    jnp.where(valid, ll, zero),
  )


def initial_state(params: InEKFParams, inputs: InEKFInputs, quat0=None, n_init: int = 1) -> State:
  """The state before the first sample (no foot yet: the first step augments the feet in contact),
  for a batch of trajectories (inputs (B, T, ...)); returns it batch-last. ``quat0`` (B, 4) wxyz:
  default the tilt of the mean specific force over the first ``n_init`` valid samples, yaw 0
  (:func:`estimator.attitude.initial_tilt`)."""
  dtype = inputs.gyro.dtype
  Bn, n = inputs.contact.shape[0], inputs.contact.shape[-1]
  if quat0 is None:
    quat0 = jax.vmap(lambda a, m: attitude.initial_tilt(a, m, n_init))(inputs.acc, inputs.valid)
  R = rotations.quat_to_mat(jnp.asarray(quat0, dtype), normalize=True)  # (B, 3, 3)
  c = inputs.contact[:, 0].astype(dtype)  # (B, N)
  wsum = jnp.sum(c, -1, keepdims=True)
  w = jnp.where(wsum > 0, c / jnp.maximum(wsum, 1.0), jnp.full_like(c, 1.0 / n))
  zf = jnp.einsum("bj,bnj->bn", R[:, 2], inputs.foot[:, 0])
  pz = jnp.asarray(params.foot_height_m, dtype) - jnp.sum(w * zf, -1)
  p = jnp.stack([jnp.zeros_like(pz), jnp.zeros_like(pz), pz])  # (3, B)
  diag = [jnp.full(3, params.p0_rot), jnp.full(3, params.p0_vel), jnp.full(3, params.p0_pos), jnp.ones(3 * n)]
  if params.bias:
    diag += [jnp.full(3, params.p0_gyro_bias), jnp.full(3, params.p0_acc_bias)]
  diag = jnp.concatenate(diag).astype(dtype)
  P = jnp.broadcast_to(jnp.diag(diag)[:, :, None], diag.shape * 2 + (Bn,))
  return State(
    R=jnp.moveaxis(R, 0, -1),
    v=jnp.zeros((3, Bn), dtype),
    p=p,
    d=jnp.broadcast_to(p[None], (n, 3, Bn)),
    theta=jnp.zeros((6, Bn), dtype),
    P=P,
    active=jnp.zeros((n, Bn), bool),
  )


def filter_batch(
  params: InEKFParams,
  inputs: InEKFInputs,
  init: State | None = None,
  quat0=None,
  return_cov=True,
  remat=False,
  n_init: int = 1,
  unroll: int = 1,
) -> InEKFEstimates:
  """The filter over a batch (inputs (B, T, ...)): one ``lax.scan`` over time of :func:`inekf_step`
  with the batch as every array's trailing axis; outputs (B, T, ...). ``init``: a batch-last
  :class:`State` (default :func:`initial_state`). ``unroll``: ``lax.scan``'s (steps per loop
  iteration; 2 and 4 cost 1.09x and 1.28x the CPU time of 1 on the 256-trajectory biped batch)."""
  dtype = inputs.gyro.dtype
  params = params.astype(dtype)
  st0 = initial_state(params, inputs, quat0, n_init) if init is None else init
  Bn, T = inputs.valid.shape
  n = inputs.contact.shape[-1]
  bl = lambda a, k: jnp.moveaxis(a, (0, 1), (-1, 0)) if k else jnp.moveaxis(a, 0, -1)  # (B, T, ...) -> (T, ..., B)
  dt = jnp.broadcast_to(jnp.broadcast_to(jnp.asarray(inputs.dt_s, dtype), (Bn,))[None, :], (T, Bn))
  xs = (
    bl(inputs.valid, 1),
    bl(inputs.gyro, 1),
    bl(inputs.acc, 1),
    bl(inputs.foot, 1),
    bl(inputs.foot_cov, 1),
    bl(inputs.contact, 1),
    bl(inputs.shank_rate, 1),
    dt,
  )
  if params.leg_velocity:
    if inputs.foot_rate is None:
      raise ValueError("leg_velocity=True needs InEKFInputs.foot_rate (make_inputs with those params)")
    xs = xs + (bl(inputs.foot_rate, 1), bl(inputs.vel_scale, 1))

  def body(st, inp):
    # the step's inputs copied out of the (T, ...) arrays once: read as fused slices of the whole
    # sequence by every kernel that uses them, the step ran 3x slower (measured)
    inp = jax.lax.optimization_barrier(inp)
    st_next, (out, nis, dof, ll) = inekf_step(params, st, inp)
    foot = inp[3]
    feet = [jnp.where(out.active[i], out.d[i], out.p + mv(out.R, foot[i])) for i in range(n)]
    y = dict(
      x=jnp.concatenate([out.p, out.v] + feet, 0), R=out.R, theta=out.theta, active=out.active, nis=nis, dof=dof, ll=ll
    )
    if return_cov:
      y["P_base"] = out.P[:9, :9]
      dg = [out.P[i, i] for i in range(out.P.shape[0])]
      for i in range(n):  # 1 for a slot not in the state (as the reference, whose state has none)
        for j in range(9 + 3 * i, 12 + 3 * i):
          dg[j] = jnp.where(out.active[i], dg[j], 1.0)
      y["var"] = jnp.stack(dg)
    return st_next, y

  if remat:
    body = jax.checkpoint(body)
  _, ys = jax.lax.scan(body, st0, xs, unroll=unroll)
  back = lambda a: jnp.moveaxis(a, (0, -1), (1, 0))  # (T, ..., B) -> (B, T, ...)
  ys = {k: back(v) for k, v in ys.items()}
  return InEKFEstimates(
    x=ys["x"],
    quat=rotations.mat_to_quat(ys["R"]),
    bias=ys["theta"],
    active=ys["active"],
    P_base=ys.get("P_base"),
    var=ys.get("var"),
    nis=ys["nis"],
    nis_dof=ys["dof"],
    loglik=ys["ll"],
  )


def first_quat(batch, dtype):
  """(B, 4) the orientation at each trajectory's first sample when the log has an orientation
  stream, else None (the accelerometer's tilt is used)."""
  meta = getattr(batch, "meta", None) or {}
  if meta.get("has_orientation", True) is False:
    return None
  q = np.asarray(batch.imu_quat)[:, 0]
  return None if not np.all(np.isfinite(q)) else jnp.asarray(q, dtype)


INIT_TILT_S = 0.25  # s of specific force averaged for the initial tilt when the log has no orientation


GROUP = 128  # trajectories per scan: the step's working set (~20 (D, D, GROUP) temporaries) stays in cache


@functools.partial(jax.jit, static_argnames=("robot", "dt_s", "dtype", "return_cov", "n_dev", "group"))
def _run(params, arrays, quat0, robot, dt_s, dtype, return_cov, n_dev=1, group=128):
  """:func:`_run_local` on each of ``n_dev`` devices' share of the batch (trajectories are
  independent: no communication)."""
  f = functools.partial(_run_local, robot=robot, dt_s=dt_s, dtype=dtype, return_cov=return_cov, group=group)
  if n_dev == 1:
    return f(params, arrays, quat0)
  mesh = jax.sharding.Mesh(np.array(jax.devices()[:n_dev]), ("batch",))
  spec = jax.sharding.PartitionSpec("batch")
  rep = jax.sharding.PartitionSpec()
  return jax.shard_map(f, mesh=mesh, in_specs=(rep, spec, spec), out_specs=spec, check_vma=False)(params, arrays, quat0)


def _run_local(params, arrays, quat0, robot, dt_s, dtype, return_cov, group):
  """Groups of ``GROUP`` trajectories one after another (``lax.map``), each one batch-last scan:
  measured in CPU time per trajectory-step on the 256-trajectory biped batch, groups of 32, 64
  and 256 cost 1.22x, 1.10x and 1.03x groups of 128, and B = 512 in one scan 2.8x B = 64 (the
  covariance temporaries of a larger batch leave the cache)."""
  n_init = max(1, int(round(INIT_TILT_S / dt_s)))
  B = arrays["mask"].shape[0]

  def one(arr, q0):
    b = kf.SensorBatch(**arr, meta={"dt_s": dt_s})
    inputs = make_inputs(params, b, dtype, robot)
    tilt = jax.vmap(lambda a, m: attitude.initial_tilt(a, m, n_init))(inputs.acc, inputs.valid)
    q0 = jnp.where(jnp.isnan(q0[:, :1]), tilt, q0)  # NaN: no orientation stream
    return filter_batch(params, inputs, quat0=q0, return_cov=return_cov, n_init=n_init)

  if B <= group or B % group:
    return one(arrays, quat0)
  G = B // group
  split = lambda a: a.reshape((G, group) + a.shape[1:])
  out = jax.lax.map(lambda xs: one(*xs), (jax.tree_util.tree_map(split, arrays), split(quat0)))
  return jax.tree_util.tree_map(lambda a: a.reshape((B,) + a.shape[2:]), out)


def sensor_arrays(batch) -> dict:
  """What :func:`run_filter` jits over (the KF's sensor fields)."""
  return kf.sensor_arrays(batch)


def run_filter(
  params: InEKFParams,
  batch,
  dtype=jnp.float32,
  return_cov: bool = False,
  robot: robot_lib.Robot | None = None,
  shard: bool | None = None,
) -> InEKFEstimates:
  """The InEKF over a padded Batch (B, T, ...), jitted.

  The orientation at the first sample comes from the log's orientation stream when it has one,
  else from the accelerometer's tilt over the first ``INIT_TILT_S`` (yaw 0); after that the filter
  uses only gyro, accelerometer, joint encoders and contact flags. float64 needs ``with jax.enable_x64(True):``.
  ``shard`` (default: when there are several devices) splits the batch over ``jax.devices()``
  (:func:`jax.shard_map`), B padded with masked copies to a multiple of the device count (times
  ``GROUP`` above ``GROUP`` trajectories per device); the padding is dropped from the result."""
  dtype = jnp.dtype(dtype)
  if dtype == jnp.float64 and not jax.config.jax_enable_x64:
    raise ValueError("run_filter(dtype=float64) needs 64-bit JAX: call it inside `with jax.enable_x64(True):`")
  robot = robot or kf.batch_robot(batch)
  kf.check_robot(robot, int(np.shape(batch.q)[-1]), int(np.shape(batch.contact)[-1]))
  q0 = first_quat(batch, dtype)
  arrays = sensor_arrays(batch)
  B = int(np.shape(arrays["mask"])[0])
  n_dev = len(jax.devices()) if shard is None or shard else 1
  per = -(-B // n_dev)
  pad = (-B) % (n_dev * (GROUP if per > GROUP else 1))  # masked copies of the last trajectory, dropped below
  if pad:
    arrays = {k: np.concatenate([np.asarray(v), np.repeat(np.asarray(v)[-1:], pad, 0)]) for k, v in arrays.items()}
    arrays["mask"][B:] = False
    q0 = None if q0 is None else jnp.concatenate([q0, jnp.repeat(q0[-1:], pad, 0)])
  if q0 is None:  # the same program with or without a stream: a flag instead of None
    q0 = jnp.full((B + pad, 4), jnp.nan, dtype)
  est = _run(params, arrays, q0, robot, kf.batch_dt(batch), dtype, return_cov, n_dev, GROUP)
  return jax.tree_util.tree_map(lambda a: a[:B], est) if pad else est


# ---- consistency ---------------------------------------------------------------------------------


def se3_error(R_true, v_true, p_true, R_est, v_est, p_est):
  """The right-invariant error ``log(X_true X_est^-1)`` restricted to (R, v, p): (..., 9) as
  (phi, v, p), NumPy float64 (for NEES against ``P_base``)."""
  R_true, R_est = np.asarray(R_true, np.float64), np.asarray(R_est, np.float64)
  dR = R_true @ np.swapaxes(R_est, -1, -2)
  phi = _so3_log_np(dR)
  Jinv = np.linalg.inv(_left_jacobian_np(phi))
  dv = np.asarray(v_true) - np.einsum("...ij,...j->...i", dR, v_est)
  dp = np.asarray(p_true) - np.einsum("...ij,...j->...i", dR, p_est)
  return np.concatenate([phi, np.einsum("...ij,...j->...i", Jinv, dv), np.einsum("...ij,...j->...i", Jinv, dp)], -1)


def _so3_log_np(R):
  c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
  t = np.arccos(c)
  w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
  s = np.sin(t)
  k = np.where(t < 1e-6, 0.5 + t * t / 12, t / (2 * np.where(t < 1e-6, 1.0, s)))
  return w * k[..., None]


def _left_jacobian_np(phi):
  t2 = np.sum(phi * phi, -1)
  t = np.sqrt(t2)
  small = t < 1e-5
  ts = np.where(small, 1.0, t)
  a2 = np.where(small, 0.5 - t2 / 24, (1 - np.cos(ts)) / ts**2)
  a3 = np.where(small, 1 / 6 - t2 / 120, (ts - np.sin(ts)) / ts**3)
  W = np.zeros(phi.shape[:-1] + (3, 3))
  W[..., 0, 1], W[..., 0, 2], W[..., 1, 2] = -phi[..., 2], phi[..., 1], -phi[..., 0]
  W[..., 1, 0], W[..., 2, 0], W[..., 2, 1] = phi[..., 2], -phi[..., 1], phi[..., 0]
  return np.eye(3) + a2[..., None, None] * W + a3[..., None, None] * (W @ W)
