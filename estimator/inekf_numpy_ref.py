"""Float64 NumPy reference of the contact-aided right-invariant EKF, written literally from the paper.

Hartley, Ghaffari, Eustice, Grizzle, "Contact-aided invariant extended Kalman filtering for robot
state estimation", IJRR 2020: the state is a matrix of SE_{2+K}(3) whose size changes with the
number K of feet in contact (Sec. 5: augmentation at touch-down, marginalisation at lift-off),
the covariance is resized with it, the update stacks every contact's rows into one observation
(``Y = X^-1 b + V``, Sec. 6.1, Joseph form), and every exponential is ``scipy.linalg.expm`` of the
full twist or system matrix. It shares nothing with :mod:`estimator.inekf` but the robot's
forward kinematics (:mod:`estimator.robot`, itself checked against MuJoCo), so it is the oracle
for the JAX scan's fixed-size masked slots, its series for Exp/G1/G2, its structured process noise
and its sequential per-foot update; and the "one trajectory at a time" baseline of
``bench/ekf_throughput.py``, as the public C++ implementations run.

Conventions as :mod:`estimator.inekf`: right-invariant error ``X_true = exp(xi) X``, xi ordered
(phi, v, p, d_1..d_K, [b_g, b_a]); IMU held over each step; ``Phi = expm(A dt)`` with A at the
prior; ``Q_d = Phi Ad_X Q Ad_X^T Phi^T dt``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from estimator import robot as robot_lib
from toolkit import rotations

G = np.array([0.0, 0.0, -9.81])


def _skew(w):
  return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _twist(xi: np.ndarray, k: int) -> np.ndarray:
  """The (5 + k)^2 Lie-algebra matrix of xi = (phi, v, p, d_1..d_k)."""
  M = np.zeros((5 + k, 5 + k))
  M[:3, :3] = _skew(xi[:3])
  for j in range(2 + k):
    M[:3, 3 + j] = xi[3 + 3 * j : 6 + 3 * j]
  return M


def _adjoint(R, cols) -> np.ndarray:
  """Ad_X of SE_{2+k}(3): blockdiag of R, with (c^ R) below the first block for each column c."""
  n = 3 * (1 + len(cols))
  Ad = np.zeros((n, n))
  for j in range(1 + len(cols)):
    Ad[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = R
  for j, c in enumerate(cols):
    Ad[3 + 3 * j : 6 + 3 * j, 0:3] = _skew(c) @ R
  return Ad


def kinematics(q: np.ndarray, rb: robot_lib.Robot, encoder_var: float, kin_var: float, qd=None):
  """Foot points (T, N, 3), their base-frame covariance (T, N, 3, 3) and, with qd, the foot links'
  rates relative to the base (T, N, 3)."""
  foot = robot_lib.foot_pos_body(q, rb, xp=np)
  J = robot_lib.foot_jacobian_body(q, rb, xp=np)
  cov = encoder_var * np.einsum("...ij,...kj->...ik", J, J) + kin_var * np.eye(3)
  if qd is None:
    return foot, cov, None
  _, _, w = robot_lib.foot_pos_vel_components(
    np, [q[..., j] for j in range(rb.n_joints)], [qd[..., j] for j in range(rb.n_joints)], rb, omega=True
  )
  w = np.stack([np.stack([np.broadcast_to(np.asarray(c, np.float64), q.shape[:-1]) for c in leg], -1) for leg in w], -2)
  return foot, cov, w


def inekf_reference(
  p: dict,
  gyro,
  acc,
  foot,
  foot_cov,
  contact,
  shank_rate,
  valid,
  dt: float,
  quat0,
  bias: bool = False,
  foot_rate=None,
  vel_scale=None,
) -> dict:
  """The filter over one trajectory. ``p``: the float fields of :class:`estimator.inekf.InEKFParams`
  as floats; arrays (T, ...) as :class:`estimator.inekf.InEKFInputs`; ``quat0`` (4,) the initial
  orientation. ``foot_rate`` (T, N, 3) ``J qd`` and ``vel_scale`` (T, N): the leg-odometry velocity
  rows (``leg_velocity=True``): each foot in contact measures the body-frame velocity
  ``R^T v = -(w x h) - J qd + R^T roll`` (a right-invariant observation ``Y = X^-1 b``,
  ``H = [0, I, 0, ...]``), noise ``leg_vel_var * vel_scale * I``, stacked with the feet's rows.
  Returns per-step posterior ``R`` (T, 3, 3), ``v``, ``p`` (T, 3), ``feet`` (T, N, 3)
  (a foot not in the state: its kinematic point), ``theta`` (T, 6), ``P_base`` (T, 9, 9),
  ``var`` (T, 9 + 3N (+6)) in slot order (1 for a foot not in the state), ``active`` (T, N),
  ``nis``, ``dof``, ``loglik`` (T,)."""
  T, N = contact.shape
  nb = 6 if bias else 0
  R = rotations.quat_to_mat_np(quat0)
  c0 = contact[0] > 0.5
  w = c0 / c0.sum() if c0.any() else np.full(N, 1.0 / N)
  pos = np.array([0.0, 0.0, p["foot_height_m"] - float(np.sum(w * (foot[0] @ R.T)[:, 2]))])
  vel = np.zeros(3)
  theta = np.zeros(6)
  feet_in: list[int] = []  # feet in the state, in augmentation order
  d: dict[int, np.ndarray] = {}
  diag = [p["p0_rot"]] * 3 + [p["p0_vel"]] * 3 + [p["p0_pos"]] * 3
  if bias:
    diag += [p["p0_gyro_bias"]] * 3 + [p["p0_acc_bias"]] * 3
  P = np.diag(diag)
  out = {k: [] for k in ("R", "v", "p", "feet", "theta", "P_base", "var", "active", "nis", "dof", "loglik")}
  prev = None
  for k in range(T):
    if not valid[k]:
      for key in out:
        out[key].append(prev[key])
      continue
    inc = contact[k] > 0.5
    # marginalise the feet that lifted off
    for f in [f for f in feet_in if not inc[f]]:
      j = feet_in.index(f)
      keep = np.r_[0 : 9 + 3 * j, 12 + 3 * j : P.shape[0]]
      P = P[np.ix_(keep, keep)]
      feet_in.remove(f)
      del d[f]
    # update: every foot in the state (all in contact now), stacked
    m = len(feet_in)
    vfeet = [] if foot_rate is None else [f for f in range(N) if inc[f]]
    rows = m + len(vfeet)
    nis = ll = 0.0
    if rows:
      dim = P.shape[0]
      H = np.zeros((3 * rows, dim))
      Nm = np.zeros((3 * rows, 3 * rows))
      Z = np.zeros(3 * rows)
      for j, f in enumerate(feet_in):
        H[3 * j : 3 * j + 3, 6:9] = -np.eye(3)
        H[3 * j : 3 * j + 3, 9 + 3 * j : 12 + 3 * j] = np.eye(3)
        Nm[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = R @ foot_cov[k, f] @ R.T
        # Z = Pi (X Y - b): Y = (h, 0, 1, [-1 at d_f]), b = (0, 0, 1, [-1 at d_f])
        Z[3 * j : 3 * j + 3] = R @ foot[k, f] + pos - d[f]
      wb = gyro[k] - theta[:3]
      for j, f in enumerate(vfeet, m):
        # Y = (R^T v, -1, 0, ...) = X^-1 b with b = (0, -1, 0, ...): Z = R Y - v
        ws = R @ (shank_rate[k, f] - theta[:3])
        roll = p["roll_radius_m"] * np.array([ws[1], -ws[0], 0.0])
        y_body = -np.cross(wb, foot[k, f]) - foot_rate[k, f] + R.T @ roll
        H[3 * j : 3 * j + 3, 3:6] = np.eye(3)
        Nm[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = p["leg_vel_var"] * vel_scale[k, f] * np.eye(3)
        Z[3 * j : 3 * j + 3] = R @ y_body - vel
      S = H @ P @ H.T + Nm
      K = P @ H.T @ np.linalg.inv(S)
      delta = K @ Z
      X = np.eye(5 + m)
      X[:3, :3], X[:3, 3], X[:3, 4] = R, vel, pos
      for j, f in enumerate(feet_in):
        X[:3, 5 + j] = d[f]
      X = scipy.linalg.expm(_twist(delta[: 9 + 3 * m], m)) @ X  # right-invariant update
      R, vel, pos = X[:3, :3], X[:3, 3], X[:3, 4]
      for j, f in enumerate(feet_in):
        d[f] = X[:3, 5 + j].copy()
      if bias:
        theta = theta + delta[9 + 3 * m :]
      IKH = np.eye(dim) - K @ H
      P = IKH @ P @ IKH.T + K @ Nm @ K.T
      nis = float(Z @ np.linalg.solve(S, Z))
      ll = -0.5 * (nis + np.linalg.slogdet(S)[1] + 3 * rows * np.log(2 * np.pi))
    dof = 3.0 * rows
    # augment the feet that touched down: d = p + R h; xi_d = xi_p (+ kinematic noise)
    for f in [f for f in range(N) if inc[f] and f not in feet_in]:
      dim = P.shape[0]
      at = 9 + 3 * len(feet_in)  # new block before the biases
      F = np.zeros((dim + 3, dim))
      F[:at, :at] = np.eye(at)
      F[at : at + 3, 6:9] = np.eye(3)
      F[at + 3 :, at:] = np.eye(dim - at)
      Gm = np.zeros((dim + 3, 3))
      Gm[at : at + 3] = R
      P = F @ P @ F.T + Gm @ foot_cov[k, f] @ Gm.T
      feet_in.append(f)
      d[f] = pos + R @ foot[k, f]
    # output in slot order
    m = len(feet_in)
    var = np.ones(9 + 3 * N + nb)
    dg = np.diag(P)
    var[:9] = dg[:9]
    feet_out = pos + foot[k] @ R.T
    for j, f in enumerate(feet_in):
      var[9 + 3 * f : 12 + 3 * f] = dg[9 + 3 * j : 12 + 3 * j]
      feet_out[f] = d[f]
    if bias:
      var[9 + 3 * N :] = dg[9 + 3 * m :]
    prev = dict(
      R=R.copy(),
      v=vel.copy(),
      p=pos.copy(),
      feet=feet_out,
      theta=theta.copy(),
      P_base=P[:9, :9].copy(),
      var=var,
      active=inc.copy(),
      nis=nis,
      dof=dof,
      loglik=ll,
    )
    for key in out:
      out[key].append(prev[key])
    # propagate over dt with this sample's IMU
    wb = gyro[k] - theta[:3]
    ab = acc[k] - theta[3:]
    cols = [vel, pos] + [d[f] for f in feet_in]
    dim = P.shape[0]
    A = np.zeros((dim, dim))
    A[3:6, 0:3] = _skew(G)
    A[6:9, 3:6] = np.eye(3)
    if bias:
      A[: 9 + 3 * m, 9 + 3 * m :] = _bias_block(R, cols)
    Phi = scipy.linalg.expm(A * dt)
    Ad = np.eye(dim)
    Ad[: 9 + 3 * m, : 9 + 3 * m] = _adjoint(R, cols)
    Q = np.zeros((dim, dim))
    Q[0:3, 0:3] = p["gyro_var"] * np.eye(3)
    Q[3:6, 3:6] = p["acc_var"] * np.eye(3)
    for j in range(m):
      Q[9 + 3 * j : 12 + 3 * j, 9 + 3 * j : 12 + 3 * j] = p["contact_var"] * np.eye(3)
    if bias:
      Q[9 + 3 * m : 12 + 3 * m, 9 + 3 * m : 12 + 3 * m] = p["gyro_bias_walk"] * np.eye(3)
      Q[12 + 3 * m :, 12 + 3 * m :] = p["acc_bias_walk"] * np.eye(3)
    PA = Phi @ Ad
    P = Phi @ P @ Phi.T + PA @ Q @ PA.T * dt
    # mean: the exact solution for a held rate and specific force, as one 5x5 expm
    Mx = np.zeros((5, 5))
    Mx[:3, :3] = _skew(wb * dt)
    Mx[:3, 3] = ab * dt
    Mx[3, 4] = dt
    E = scipy.linalg.expm(Mx)
    ws = (shank_rate[k] - theta[None, :3]) @ R.T
    for f in feet_in:
      d[f] = d[f] + p["roll_radius_m"] * np.array([ws[f, 1], -ws[f, 0], 0.0]) * dt
    pos = pos + vel * dt + R @ E[:3, 4] + 0.5 * G * dt * dt
    vel = vel + R @ E[:3, 3] + G * dt
    R = R @ E[:3, :3]
  res = {k: np.asarray(v) for k, v in out.items()}
  return res


def _bias_block(R, cols) -> np.ndarray:
  """A's bias columns for the right-invariant error: ``-Ad_X`` applied to (b_g -> phi, b_a -> v)."""
  n = 3 * (1 + len(cols))
  B = np.zeros((n, 6))
  Ad = _adjoint(R, cols)
  B[:, 0:3] = -Ad[:, 0:3]  # gyro bias enters like gyro noise (the phi input)
  B[:, 3:6] = -Ad[:, 3:6]  # accelerometer bias like accelerometer noise (the v input)
  return B
