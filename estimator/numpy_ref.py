"""Float64 NumPy reference of the filter, written literally, plus synthetic test data.

:func:`filter_reference` is the report's filter as printed, for N feet: the (6+3N)-state A, B
(eq. (9)), the 7N-row z, H (eqs. (19)-(20), :func:`measurement_matrix`), the 7N x 7N solve of
eq. (23), updates (24)-(25), Q and R of eqs. (26)-(27), with the same physical corrections as
:mod:`estimator.filter` (specific force, dt^2/2, body-frame gyro, P_r in eq. (19)'s second row).
The biped (N = 2) is the report's 12 states and 14 rows. It never touches JAX, so it is the oracle
for the JAX scan and the "straightforward NumPy loop" baseline of ``bench/ekf_throughput.py``.
:func:`attitude_reference` is the same for :mod:`estimator.attitude`.

:func:`synthetic_batch` builds kinematically consistent walking data for the biped: a smooth base
trajectory, feet fixed on the ground in stance and on smooth arcs in swing, joint angles by
inverse kinematics of the model's own legs, IMU readings from the analytic motion, optional
noise. :func:`synthetic_legged_batch` does the same for any :class:`estimator.robot.Robot` (a trot).
"""

from __future__ import annotations

import numpy as np

from estimator import data, kinematics
from estimator import robot as robot_lib
from toolkit import rotations

G_WORLD = np.array([0.0, 0.0, -9.81])


def params_dict(params) -> dict[str, float]:
  """FilterParams -> {name: float} (plus the static fields), for the NumPy code."""
  out = {}
  for k in (
    "q_pos",
    "q_vel",
    "q_foot_l",
    "q_foot_r",
    "r_pos",
    "r_vel",
    "r_height_l",
    "r_height_r",
    "foot_height_m",
    "swing_scale",
    "ramp_s",
    "force_full_n",
    "p0_pos",
    "p0_vel",
    "p0_foot",
    "roll_radius_m",
  ):
    out[k] = float(np.asarray(getattr(params, k)))
  out["decimation"] = int(params.decimation)
  out["decimation_mode"] = str(params.decimation_mode)
  return out


def _foot_noise(p: dict, n_feet: int):
  """Per-foot (q_foot, r_height): the biped's (l, r) for N = 2, the ``_l`` values otherwise
  (as :func:`estimator.filter.foot_noise`)."""
  if n_feet == 2:
    return [p["q_foot_l"], p["q_foot_r"]], [p["r_height_l"], p["r_height_r"]]
  return [p["q_foot_l"]] * n_feet, [p["r_height_l"]] * n_feet


def _rodrigues(axis, angle: np.ndarray) -> np.ndarray:
  """(..., 3, 3) rotations by ``angle`` (...) about the unit ``axis`` (3,)."""
  a = np.asarray(axis, np.float64)
  K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
  c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
  return c * np.eye(3) + s * K + (1 - c) * np.outer(a, a)


def foot_link_rate_reference(q: np.ndarray, qd: np.ndarray, rb: robot_lib.Robot) -> np.ndarray:
  """Each foot link's angular velocity relative to the base, in the base frame, (T, N, 3): the
  chain walked literally with 3x3 matrices (link frames, then each hinge's rotation)."""
  out = np.zeros(q.shape[:-1] + (rb.n_feet, 3))
  for leg, links in enumerate(rb.legs):
    rot = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3))
    for link in links:
      rot = rot @ np.asarray(link.rot)
      for jt in link.joints:
        if jt.kind != "hinge":
          continue
        out[..., leg, :] += (rot @ np.asarray(jt.axis)) * qd[..., jt.index : jt.index + 1]
        rot = rot @ _rodrigues(jt.axis, q[..., jt.index] - jt.qpos0)
  return out


def make_inputs_reference(
  params, traj: dict[str, np.ndarray], dt: float, robot: robot_lib.Robot | None = None
) -> dict[str, np.ndarray]:
  """The measurement model for one trajectory (no batch axis), in NumPy float64.
  ``robot``: default the biped."""
  rb = robot or robot_lib.biped()
  p = params_dict(params)
  R = rotations.quat_to_mat_np(np.asarray(traj["imu_quat"], np.float64))
  acc = np.asarray(traj["acc"], np.float64)
  gyro = np.asarray(traj["gyro"], np.float64)
  u = np.einsum("tij,tj->ti", R, acc) + G_WORLD  # eq. (5), specific force + gravity
  q, qd = np.asarray(traj["q"], np.float64), np.asarray(traj["qd"], np.float64)
  pb, vb = robot_lib.foot_pos_vel_body(q, qd, rb, xp=np)
  z_pos = -np.einsum("tij,tlj->tli", R, pb)
  z_vel = -np.einsum("tij,tlj->tli", R, np.cross(gyro[:, None, :], pb) + vb)
  # rolling foot sphere: the foot link's world angular velocity x (r e_z), r = roll_radius_m
  w_world = np.einsum("tij,tlj->tli", R, gyro[:, None, :] + foot_link_rate_reference(q, qd, rb))
  u_foot = p["roll_radius_m"] * np.cross(w_world, np.array([0.0, 0.0, 1.0]))
  z_vel = z_vel + u_foot
  contact = np.asarray(traj["contact"], np.float64)
  T, n_feet = contact.shape
  ramp = np.ones_like(contact)
  if p["ramp_s"] > 0:
    for leg in range(n_feet):
      n = 10**7
      for t in range(T):
        n = n + 1 if contact[t, leg] > 0.5 else 0
        ramp[t, leg] = min(n * dt / p["ramp_s"], 1.0)
  force_w = np.ones_like(contact)
  if p["force_full_n"] > 0:
    force_w = np.clip(np.asarray(traj["contact_force"], np.float64) / p["force_full_n"], 0, 1)
  trust = contact * np.minimum(ramp, force_w)
  mask = np.asarray(traj["mask"], bool)
  fresh = np.asarray(traj["joint_fresh"], bool)
  on_grid = (np.arange(T) % p["decimation"]) == 0
  update = mask & fresh & on_grid
  predict = mask & (on_grid if p["decimation_mode"] == "filter_dt" else True)
  return dict(
    u=u, z_pos=z_pos, z_vel=z_vel, trust=trust, valid=mask, update=update, predict=predict, dt=dt, u_foot=u_foot
  )


def measurement_matrix(n_feet: int) -> np.ndarray:
  """H of eq. (20) for N feet: rows p - p_foot_i (3N), v (3N), foot heights (N); (7N, 6 + 3N)."""
  n = 6 + 3 * n_feet
  H = np.zeros((7 * n_feet, n))
  for f in range(n_feet):
    H[3 * f : 3 * f + 3, 0:3] = np.eye(3)  # eqs. (11)-(12)
    H[3 * f : 3 * f + 3, 6 + 3 * f : 9 + 3 * f] = -np.eye(3)
    H[3 * n_feet + 3 * f : 3 * n_feet + 3 * f + 3, 3:6] = np.eye(3)  # eqs. (14)-(15)
    H[6 * n_feet + f, 8 + 3 * f] = 1.0  # eq. (16)
  return H


def filter_reference(
  params,
  traj: dict[str, np.ndarray],
  dt: float = 1e-3,
  inputs: dict[str, np.ndarray] | None = None,
  robot: robot_lib.Robot | None = None,
):
  """The literal (6+3N)-state filter over one trajectory. Returns dict of x (T, 6+3N),
  P (T, 6+3N, 6+3N), nis (T,), nis_dof (T,), loglik (T,) with the conventions of
  :mod:`estimator.filter`. ``robot``: default the biped (N = 2: the report's 12 states, 14 rows)."""
  p = params_dict(params)
  inp = inputs if inputs is not None else make_inputs_reference(params, traj, dt, robot)
  T, n_feet = inp["trust"].shape
  n = 6 + 3 * n_feet
  q_foot, r_height = _foot_noise(p, n_feet)
  I3, Z3 = np.eye(3), np.zeros((3, 3))
  H = measurement_matrix(n_feet)  # eq. (20)
  # initial state (same convention as filter.initial_state)
  zp0, w0 = inp["z_pos"][0], inp["trust"][0]
  w_eff = w0 / w0.sum() if w0.sum() > 0 else np.full(n_feet, 1.0 / n_feet)
  p0 = np.array([0.0, 0.0, p["foot_height_m"] + np.sum(w_eff * zp0[:, 2])])
  x = np.concatenate([p0, np.zeros(3)] + [p0 - zp0[f] for f in range(n_feet)])
  P = np.diag(np.repeat([p["p0_pos"], p["p0_vel"]] + [p["p0_foot"]] * n_feet, 3))
  xs, Ps = np.zeros((T, n)), np.zeros((T, n, n))
  nis, dof, ll = np.zeros(T), np.zeros(T), np.zeros(T)
  foot = np.concatenate([np.repeat(np.arange(n_feet), 3)] * 2 + [np.arange(n_feet)])  # row -> foot
  for t in range(T):
    if not inp["valid"][t]:
      xs[t], Ps[t] = x, P
      continue
    dt_t = dt if inp["predict"][t] else 0.0
    gate = 1.0 + (1.0 - inp["trust"][t]) * p["swing_scale"]
    A = np.eye(n)
    A[0:3, 3:6] = dt_t * I3  # eq. (9)
    B = np.vstack([0.5 * dt_t**2 * I3, dt_t * I3] + [Z3] * n_feet)  # eq. (9), dt^2/2 (report: I_3)
    Q = np.diag(
      dt_t
      * np.concatenate(
        [np.full(3, p["q_pos"]), np.full(3, p["q_vel"])] + [np.full(3, q_foot[f] * gate[f]) for f in range(n_feet)]
      )
    )  # eq. (26)
    x = A @ x + B @ inp["u"][t]  # eq. (21)
    x[6:] += dt_t * inp["u_foot"][t].reshape(3 * n_feet)  # rolling feet
    P = A @ P @ A.T + Q  # eq. (22)
    if inp["update"][t]:
      z = np.concatenate(
        [inp["z_pos"][t].reshape(-1), inp["z_vel"][t].reshape(-1), [p["foot_height_m"]] * n_feet]
      )  # eq. (19)
      r = (
        np.concatenate([np.full(3 * n_feet, p["r_pos"]), np.full(3 * n_feet, p["r_vel"]), np.asarray(r_height)])
        * gate[foot]
      )  # eq. (27)
      S = H @ P @ H.T + np.diag(r)
      K = np.linalg.solve(S, H @ P).T  # eq. (23): P H^T S^-1 (S symmetric)
      nu = z - H @ x
      x = x + K @ nu  # eq. (24)
      P = (np.eye(n) - K @ H) @ P  # eq. (25)
      P = 0.5 * (P + P.T)
      # Sequential decomposition of the joint innovation (row order of eq. (19)): the in-contact
      # rows' share of the NIS and log-likelihood.
      L = np.linalg.cholesky(S)
      w = np.linalg.solve(L, nu)
      act = inp["trust"][t][foot] > 0
      nis[t] = np.sum(w[act] ** 2)
      ll[t] = np.sum(-0.5 * (np.log(2 * np.pi * np.diag(L)[act] ** 2) + w[act] ** 2))
      dof[t] = act.sum()
    xs[t], Ps[t] = x, P
  return dict(x=xs, P=Ps, nis=nis, nis_dof=dof, loglik=ll)


def dense_posterior_mean(params, inputs: dict[str, np.ndarray], x0: np.ndarray, P0: np.ndarray):
  """E[x_k | all z] for one trajectory by dense Gaussian conditioning (the smoother's oracle).

  Unknowns X = (x_-1, x_0, ..., x_T-1): prior x_-1 ~ N(x0, P0), x_k = A x_k-1 + B u_k + w_k
  (Q_k), z_k = H x_k + v_k (R_k), with the same A, B, Q, H, R, z as :func:`filter_reference`
  (every step predicted and updated). Solves the (12 (T+1))^2 information system.
  """
  p = params_dict(params)
  u, zp, zv, tr, zh = (np.asarray(inputs[k], np.float64) for k in ("u_world", "z_pos", "z_vel", "trust", "z_height"))
  dt = float(np.asarray(inputs["dt_s"]))
  T = u.shape[0]
  n = 12 * (T + 1)
  Lam, eta = np.zeros((n, n)), np.zeros(n)
  I3, Z3 = np.eye(3), np.zeros((3, 3))
  H = np.block(
    [
      [I3, Z3, -I3, Z3],
      [I3, Z3, Z3, -I3],
      [Z3, I3, Z3, Z3],
      [Z3, I3, Z3, Z3],
      [np.zeros((1, 6)), np.array([[0, 0, 1]]), np.zeros((1, 3))],
      [np.zeros((1, 9)), np.array([[0, 0, 1]])],
    ]
  )
  A = np.eye(12)
  A[0:3, 3:6] = dt * I3
  B = np.vstack([0.5 * dt * dt * I3, dt * I3, Z3, Z3])
  P0i = np.linalg.inv(P0)
  Lam[:12, :12] += P0i
  eta[:12] += P0i @ x0
  for k in range(T):
    g = 1.0 + (1.0 - tr[k]) * p["swing_scale"]
    Qi = np.diag(
      1.0
      / (
        dt
        * np.concatenate(
          [
            np.full(3, p["q_pos"]),
            np.full(3, p["q_vel"]),
            np.full(3, p["q_foot_l"] * g[0]),
            np.full(3, p["q_foot_r"] * g[1]),
          ]
        )
      )
    )
    a, b = slice(12 * k, 12 * k + 12), slice(12 * k + 12, 12 * k + 24)
    M = np.hstack([-A, np.eye(12)])  # x_k - A x_k-1
    idx = np.r_[12 * k : 12 * k + 24]
    Lam[np.ix_(idx, idx)] += M.T @ Qi @ M
    eta[idx] += M.T @ Qi @ (B @ u[k])
    del a
    z = np.concatenate([zp[k, 0], zp[k, 1], zv[k, 0], zv[k, 1], zh[k]])
    r = np.concatenate(
      [
        np.full(3, p["r_pos"] * g[0]),
        np.full(3, p["r_pos"] * g[1]),
        np.full(3, p["r_vel"] * g[0]),
        np.full(3, p["r_vel"] * g[1]),
        [p["r_height_l"] * g[0], p["r_height_r"] * g[1]],
      ]
    )
    Lam[b, b] += H.T @ np.diag(1.0 / r) @ H
    eta[b] += H.T @ (z / r)
  X = np.linalg.solve(Lam, eta).reshape(T + 1, 12)
  return X[1:]


def simulate_linear_gaussian(params, n_runs: int, T: int, seed: int, dt: float = 1e-3):
  """Truth and measurements drawn from exactly the model the filter assumes (eqs. (8), (18),
  (26), (27)) with a walking contact pattern (150-step stances, 10-step double support).

  Returns dict: inputs (the fields of ``estimator.filter.Inputs``, leading N), x0 (12,) and
  P0 (12, 12) of the prior the truth is drawn from, truth (N, T, 12).
  """
  p = params_dict(params)
  rng = np.random.default_rng(seed)
  t = np.arange(T)
  contact = np.stack([(t // 150) % 2 == 0, (t // 150) % 2 == 1], -1).astype(float)
  contact[(t % 150) < 10] = 1.0  # double support at each switch
  gate = 1.0 + (1.0 - contact) * p["swing_scale"]
  u = rng.normal(0, 2.0, (n_runs, T, 3))
  P0 = np.diag(np.repeat([p["p0_pos"], p["p0_vel"], p["p0_foot"], p["p0_foot"]], 3))
  x_hat0 = np.concatenate([[0, 0, 0.6], [0, 0, 0], [0, 0.1, 0.03], [0, -0.1, 0.03]])
  x = x_hat0 + rng.multivariate_normal(np.zeros(12), P0, n_runs)
  truth = np.zeros((n_runs, T, 12))
  z_pos = np.zeros((n_runs, T, 2, 3))
  z_vel = np.zeros((n_runs, T, 2, 3))
  z_h = np.zeros((n_runs, T, 2))
  for k in range(T):
    q = dt * np.concatenate(
      [
        np.full(3, p["q_pos"]),
        np.full(3, p["q_vel"]),
        np.full(3, p["q_foot_l"] * gate[k, 0]),
        np.full(3, p["q_foot_r"] * gate[k, 1]),
      ]
    )
    x[:, 0:3] += dt * x[:, 3:6] + 0.5 * dt * dt * u[:, k]
    x[:, 3:6] += dt * u[:, k]
    x += rng.normal(size=x.shape) * np.sqrt(q)
    truth[:, k] = x
    for leg in range(2):
      foot = x[:, 6 + 3 * leg : 9 + 3 * leg]
      z_pos[:, k, leg] = x[:, 0:3] - foot + rng.normal(size=(n_runs, 3)) * np.sqrt(p["r_pos"] * gate[k, leg])
      z_vel[:, k, leg] = x[:, 3:6] + rng.normal(size=(n_runs, 3)) * np.sqrt(p["r_vel"] * gate[k, leg])
      r_h = p["r_height_l" if leg == 0 else "r_height_r"] * gate[k, leg]
      z_h[:, k, leg] = foot[:, 2] + rng.normal(size=n_runs) * np.sqrt(r_h)  # eq. (16)
  inputs = dict(
    dt_s=np.full(n_runs, dt),
    valid=np.ones((n_runs, T), bool),
    predict=np.ones((n_runs, T), bool),
    update=np.ones((n_runs, T), bool),
    u_world=u,
    z_pos=z_pos,
    z_vel=z_vel,
    trust=np.broadcast_to(contact, (n_runs, T, 2)).copy(),
    z_height=z_h,
  )
  return dict(inputs=inputs, x0=x_hat0, P0=P0, truth=truth)


# ----------------------------------------------------------------------------------------------
# Synthetic, kinematically consistent walking data.


def _rot_zyx(yaw, pitch, roll):
  cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
  R = np.empty(np.shape(yaw) + (3, 3))
  R[..., 0, 0] = cy * cp
  R[..., 0, 1] = cy * sp * sr - sy * cr
  R[..., 0, 2] = cy * sp * cr + sy * sr
  R[..., 1, 0] = sy * cp
  R[..., 1, 1] = sy * sp * sr + cy * cr
  R[..., 1, 2] = sy * sp * cr - cy * sr
  R[..., 2, 0] = -sp
  R[..., 2, 1] = cp * sr
  R[..., 2, 2] = cp * cr
  return R


def _softplus(x):
  return np.logaddexp(0.0, x)


class _Walk:
  """Analytic base pose and feet of one synthetic walk (functions of time)."""

  def __init__(self, rng, h, t_stand=0.4, step_s=0.33, dsup_s=0.05):
    self.h = h
    self.v = rng.uniform(0.2, 0.6)
    self.sway = rng.uniform(0.01, 0.03)
    self.yaw_amp = rng.uniform(0.0, 0.2)
    self.yaw_per = rng.uniform(3.0, 6.0)
    self.z0 = rng.uniform(0.56, 0.59)
    self.tilt = rng.uniform(0.0, 0.04, size=2)
    self.t0, self.Ts, self.sw = t_stand, step_s, step_s - dsup_s
    self.offset = np.array([[-0.07, 0.095], [-0.07, -0.095]])

  def base(self, t):
    t = np.asarray(t, np.float64)
    s = self.v * 0.25 * (_softplus((t - self.t0 - 0.5) / 0.25) - _softplus((-self.t0 - 0.5) / 0.25))
    ramp = 1.0 / (1.0 + np.exp(-(t - self.t0 - 0.3) / 0.1))
    ph = np.pi * (t - self.t0) / self.Ts
    pos = np.stack([s, self.sway * ramp * np.sin(ph), self.z0 + 0.008 * ramp * np.cos(2 * ph)], -1)
    yaw = self.yaw_amp * np.sin(2 * np.pi * t / self.yaw_per)
    pitch = self.tilt[0] * ramp * np.sin(2 * ph + 0.3)
    roll = self.tilt[1] * ramp * np.sin(ph)
    return pos, _rot_zyx(yaw, pitch, roll), yaw

  def stances(self, leg, t_end):
    """[(t_on, t_off)] stance intervals of a foot."""
    first_off = self.t0 + leg * self.Ts
    out = [(-1.0, first_off)]
    t = first_off + self.sw
    while t < t_end + 2 * self.Ts:
      out.append((t, t + 2 * self.Ts - self.sw))
      t = t + 2 * self.Ts
    return out

  def foothold(self, leg, t_on, t_off):
    tm = 0.0 if t_on < 0 else 0.5 * (t_on + t_off)
    pos, _, yaw = self.base(tm)
    c, s = np.cos(yaw), np.sin(yaw)
    off = self.offset[leg]
    return np.array([pos[0] + c * off[0] - s * off[1], pos[1] + s * off[0] + c * off[1], self.h])

  def feet(self, t):
    """World foot positions (T, 2, 3) and contact flags (T, 2)."""
    t = np.asarray(t, np.float64)
    pf = np.zeros(t.shape + (2, 3))
    contact = np.zeros(t.shape + (2,))
    for leg in range(2):
      st = self.stances(leg, float(t.max()))
      holds = [self.foothold(leg, a, b) for a, b in st]
      for k, (a, b) in enumerate(st):
        on = (t >= a) & (t < b)
        pf[on, leg] = holds[k]
        contact[on, leg] = 1.0
        if k + 1 < len(st):
          a2 = st[k + 1][0]
          sw = (t >= b) & (t < a2)
          u = (t[sw] - b) / (a2 - b)
          sm = u * u * (3 - 2 * u)
          pf[sw, leg] = holds[k] + sm[:, None] * (holds[k + 1] - holds[k])
          pf[sw, leg, 2] = self.h + 0.07 * np.sin(np.pi * u) ** 2
    return pf, contact


def _ik(target_body: np.ndarray, iters: int = 30) -> np.ndarray:
  """Joint angles (N, 6) putting both feet at target_body (N, 2, 3), Newton from q = 0."""
  q = np.zeros(target_body.shape[:-2] + (6,))
  chain = kinematics.default_chain()
  for _ in range(iters):
    p = kinematics.foot_pos_body(q, chain)
    J = kinematics.foot_jacobian_body(q, chain)
    for leg in range(2):
      idx = chain.jnt_index[leg]
      Jl = J[..., leg, :, :][..., idx]
      dq = np.linalg.solve(Jl, (target_body[..., leg, :] - p[..., leg, :])[..., None])[..., 0]
      q[..., idx] += dq
  return q


def synthetic_trajectory(
  seed: int, seconds: float = 4.0, dt: float = 1e-3, h: float = 0.03, noise: dict[str, float] | None = None
) -> dict[str, np.ndarray]:
  """One consistent walk, 1/dt Hz. ``noise`` std devs: acc (m/s^2), gyro (rad/s), quat (rad),
  q (rad), qd (rad/s); all zero by default (noise-free, kinematically exact)."""
  rng = np.random.default_rng(seed)
  walk = _Walk(rng, h)
  n = int(round(seconds / dt))
  t = np.arange(n) * dt
  eps = 1e-4
  pos, R, _ = walk.base(t)
  pp, Rp, _ = walk.base(t + eps)
  pm, Rm, _ = walk.base(t - eps)
  vel = (pp - pm) / (2 * eps)
  acc_w = (pp - 2 * pos + pm) / eps**2
  Rdot = (Rp - Rm) / (2 * eps)
  W = np.einsum("tji,tjk->tik", R, Rdot)  # R^T Rdot = [w_body]x
  gyro = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
  pf, contact = walk.feet(t)
  pfp, _ = walk.feet(t + eps)
  pfm, _ = walk.feet(t - eps)
  vf = (pfp - pfm) / (2 * eps)
  vf[contact > 0.5] = 0.0
  pb = np.einsum("tji,tlj->tli", R, pf - pos[:, None, :])
  vrel = np.einsum("tji,tlj->tli", R, vf - vel[:, None, :]) - np.cross(gyro[:, None, :], pb)
  q = _ik(pb)
  J = kinematics.foot_jacobian_body(q)
  chain = kinematics.default_chain()
  qd = np.zeros_like(q)
  for leg in range(2):
    idx = chain.jnt_index[leg]
    qd[:, idx] = np.linalg.solve(J[:, leg][..., idx], vrel[:, leg][..., None])[..., 0]
  acc_b = np.einsum("tji,tj->ti", R, acc_w - G_WORLD)
  quat = rotations.mat_to_quat_np(R)
  out = dict(
    t=t,
    imu_quat=quat.copy(),
    gyro=gyro.copy(),
    acc=acc_b.copy(),
    q=q.copy(),
    qd=qd.copy(),
    contact=contact,
    contact_force=contact * 14.96 * 9.81 / np.maximum(contact.sum(-1, keepdims=True), 1.0),
    true_pos=pos,
    true_vel=vel,
    true_quat=quat,
    true_foot_pos=pf,
  )
  nz = {"acc": 0.0, "gyro": 0.0, "quat": 0.0, "q": 0.0, "qd": 0.0, **(noise or {})}
  out["acc"] = out["acc"] + nz["acc"] * rng.standard_normal(acc_b.shape)
  out["gyro"] = out["gyro"] + nz["gyro"] * rng.standard_normal(gyro.shape)
  out["q"] = out["q"] + nz["q"] * rng.standard_normal(q.shape)
  out["qd"] = out["qd"] + nz["qd"] * rng.standard_normal(qd.shape)
  if nz["quat"] > 0:
    dth = nz["quat"] * rng.standard_normal((n, 3))
    half = 0.5 * dth
    dq = np.concatenate([np.ones((n, 1)), half], -1)
    dq /= np.linalg.norm(dq, axis=-1, keepdims=True)
    w1, v1 = quat[:, :1], quat[:, 1:]
    w2, v2 = dq[:, :1], dq[:, 1:]
    out["imu_quat"] = np.concatenate(
      [w1 * w2 - np.sum(v1 * v2, -1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], -1
    )
  return out


DEFAULT_NOISE = {"acc": 0.1, "gyro": 0.005, "quat": 0.002, "q": 2e-4, "qd": 0.02}


def synthetic_batch(
  n: int = 4,
  seconds: float = 4.0,
  seed: int = 0,
  dt: float = 1e-3,
  noise: dict[str, float] | None = None,
  lengths=None,
  dtype=np.float32,
):
  """A padded :class:`estimator.data.Batch` of ``n`` synthetic walks (``lengths`` in steps,
  default all full); padding holds the last sample, like :func:`estimator.data.load`."""
  T = int(round(seconds / dt))
  lengths = np.full(n, T) if lengths is None else np.asarray(lengths)
  trajs = [synthetic_trajectory(seed * 1000 + i, seconds, dt, noise=noise) for i in range(n)]
  fields = (
    "imu_quat",
    "gyro",
    "acc",
    "q",
    "qd",
    "contact",
    "contact_force",
    "true_pos",
    "true_vel",
    "true_quat",
    "true_foot_pos",
  )
  arr = {k: np.stack([tr[k] for tr in trajs]).astype(dtype) for k in fields}
  t = np.stack([tr["t"] for tr in trajs])
  mask = np.arange(T)[None, :] < lengths[:, None]
  for b in range(n):
    L = lengths[b]
    for k in fields:
      arr[k][b, L:] = arr[k][b, L - 1]
  return data.Batch(
    t=t,
    mask=mask,
    joint_fresh=mask.copy(),
    lengths=lengths,
    names=[f"synthetic_{seed}_{i}" for i in range(n)],
    meta={"dt_s": dt, "source": "synthetic", "noise": dict(noise or {})},
    traj_attrs=[{} for _ in range(n)],
    **arr,
  )


def traj_dict(batch, b: int) -> dict[str, np.ndarray]:
  """Trajectory ``b`` of a Batch as a dict of float64 arrays (for the reference)."""
  keys = ("imu_quat", "gyro", "acc", "q", "qd", "contact", "contact_force", "joint_fresh", "mask")
  return {k: np.asarray(getattr(batch, k)[b], np.float64 if k not in ("joint_fresh", "mask") else bool) for k in keys}


def nominal_joints(rb: robot_lib.Robot, model) -> np.ndarray:
  """(n_joints,) the middle of each limited joint's range (0 where unlimited), rad or m."""
  q = np.zeros(rb.n_joints)
  for i, name in enumerate(rb.joint_names):
    j = model.joint(name).id
    if model.jnt_limited[j]:
      q[i] = 0.5 * (model.jnt_range[j, 0] + model.jnt_range[j, 1])
  return q


def _ik_robot(rb: robot_lib.Robot, target_body: np.ndarray, q0: np.ndarray, iters: int = 40) -> np.ndarray:
  """Joint coordinates (T, n_joints) putting every foot at target_body (T, N, 3): Gauss-Newton
  from q0 with each leg's pseudo-inverse (legs with more than 3 joints: the minimum-norm step)."""
  q = np.broadcast_to(q0, target_body.shape[:-2] + q0.shape).copy()
  cols = [sorted({jt.index for link in leg for jt in link.joints}) for leg in rb.legs]
  for _ in range(iters):
    p = robot_lib.foot_pos_body(q, rb, xp=np)
    if np.abs(p - target_body).max() < 1e-13:
      break
    J = robot_lib.foot_jacobian_body(q, rb, xp=np)
    for leg, idx in enumerate(cols):
      step = np.linalg.pinv(J[..., leg, :, :][..., idx]) @ (target_body[..., leg, :] - p[..., leg, :])[..., None]
      q[..., idx] += step[..., 0]
  return q


def synthetic_legged_trajectory(
  rb: robot_lib.Robot, q_nominal: np.ndarray, seed: int, seconds: float = 2.0, dt: float = 1e-3, h: float = 0.02
) -> dict[str, np.ndarray]:
  """One kinematically consistent trot of any robot: a smooth base motion (forward walk with
  sway, small roll/pitch/yaw oscillations), each foot fixed on the ground (centre at height
  ``h``) in stance and on a smooth arc in swing (period 0.5 s, duty 0.6, feet in diagonal pairs
  for N = 4, evenly phased otherwise), joints by inverse kinematics of the robot's own legs, IMU
  readings from the analytic motion. Noise-free. Same fields as :func:`synthetic_trajectory`."""
  rng = np.random.default_rng(seed)
  n = int(round(seconds / dt))
  t = np.arange(n) * dt
  p_nom = robot_lib.foot_pos_body(q_nominal, rb, xp=np)  # (N, 3)
  z0 = h - float(np.mean(p_nom[:, 2]))  # base height that puts the nominal feet on the ground
  vx, a_s, f_s = rng.uniform(0.2, 0.4), rng.uniform(0.005, 0.015), rng.uniform(1.5, 2.5)
  ang = rng.uniform(0.01, 0.04, 3)
  ph = rng.uniform(0, 2 * np.pi, 4)

  def base(tt):
    pos = np.stack(
      [vx * tt, a_s * np.sin(2 * np.pi * f_s * tt + ph[0]), z0 + 0.5 * a_s * np.sin(4 * np.pi * f_s * tt + ph[1])], -1
    )
    yaw = ang[0] * np.sin(2 * np.pi * 0.7 * tt + ph[2])
    pitch = ang[1] * np.sin(2 * np.pi * f_s * tt + ph[3])
    roll = ang[2] * np.sin(2 * np.pi * f_s * tt)
    return pos, _rot_zyx(yaw, pitch, roll)

  eps = 1e-4
  pos, R = base(t)
  pp, Rp = base(t + eps)
  pm, Rm = base(t - eps)
  vel = (pp - pm) / (2 * eps)
  acc_w = (pp - 2 * pos + pm) / eps**2
  W = np.einsum("tji,tjk->tik", R, (Rp - Rm) / (2 * eps))  # R^T Rdot = [w_body]x
  gyro = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
  # gait: stance when the phase is below the duty factor
  period, duty = 0.5, 0.6
  offs = [0.0, 0.5, 0.5, 0.0] if rb.n_feet == 4 else [k / rb.n_feet for k in range(rb.n_feet)]

  def feet(tt):
    pf = np.zeros(tt.shape + (rb.n_feet, 3))
    contact = np.zeros(tt.shape + (rb.n_feet,))
    for leg in range(rb.n_feet):
      cyc = tt / period + offs[leg]
      k, u = np.floor(cyc), cyc - np.floor(cyc)
      contact[..., leg] = u < duty

      def hold(kk, leg):  # foothold of stance kk: under the nominal foot at mid-stance
        tm = (kk - offs[leg] + 0.5 * duty) * period
        pb, Rb = base(tm)
        g = pb + np.einsum("...ij,j->...i", Rb, p_nom[leg])
        g[..., 2] = h
        return g

      a, b = hold(k, leg), hold(k + 1, leg)
      s = np.clip((u - duty) / (1 - duty), 0.0, 1.0)
      sm = (s * s * (3 - 2 * s))[..., None]
      arc = a + sm * (b - a)
      arc[..., 2] += 0.05 * np.sin(np.pi * s) ** 2
      pf[..., leg, :] = np.where((u < duty)[..., None], a, arc)
    return pf, contact

  pf, contact = feet(t)
  vf = (feet(t + eps)[0] - feet(t - eps)[0]) / (2 * eps)
  vf[contact > 0.5] = 0.0
  pb = np.einsum("tji,tlj->tli", R, pf - pos[:, None, :])
  vrel = np.einsum("tji,tlj->tli", R, vf - vel[:, None, :]) - np.cross(gyro[:, None, :], pb)
  q = _ik_robot(rb, pb, q_nominal)
  J = robot_lib.foot_jacobian_body(q, rb, xp=np)
  qd = np.zeros_like(q)
  for leg, links in enumerate(rb.legs):
    idx = sorted({jt.index for link in links for jt in link.joints})
    qd[:, idx] = (np.linalg.pinv(J[:, leg][..., idx]) @ vrel[:, leg][..., None])[..., 0]
  quat = rotations.mat_to_quat_np(R)
  return dict(
    t=t,
    imu_quat=quat.copy(),
    gyro=gyro,
    acc=np.einsum("tji,tj->ti", R, acc_w - G_WORLD),
    q=q,
    qd=qd,
    contact=contact,
    contact_force=contact * 100.0,
    true_pos=pos,
    true_vel=vel,
    true_quat=quat,
    true_foot_pos=pf,
    ik_residual_m=np.abs(robot_lib.foot_pos_body(q, rb, xp=np) - pb).max(),
  )


def synthetic_legged_batch(
  rb: robot_lib.Robot,
  q_nominal: np.ndarray,
  n: int = 2,
  seconds: float = 2.0,
  seed: int = 0,
  dt: float = 1e-3,
  dtype=np.float32,
):
  """A :class:`estimator.data.Batch` of ``n`` :func:`synthetic_legged_trajectory` trots of ``rb``
  (all full length; ``meta`` carries the robot's names, not its file: pass ``robot=rb`` to the
  filter)."""
  T = int(round(seconds / dt))
  trajs = [synthetic_legged_trajectory(rb, q_nominal, seed * 1000 + i, seconds, dt) for i in range(n)]
  keys = ("imu_quat", "gyro", "acc", "q", "qd", "contact", "contact_force", "true_pos", "true_vel", "true_quat")
  arr = {k: np.stack([tr[k] for tr in trajs]).astype(dtype) for k in keys + ("true_foot_pos",)}
  mask = np.ones((n, T), bool)
  return data.Batch(
    t=np.stack([tr["t"] for tr in trajs]),
    mask=mask,
    joint_fresh=mask.copy(),
    lengths=np.full(n, T),
    names=[f"synthetic_{rb.name}_{seed}_{i}" for i in range(n)],
    meta={
      "dt_s": dt,
      "source": "synthetic",
      "foot_names": list(rb.foot_names),
      "joint_names": list(rb.joint_names),
      "base_frame": rb.base_frame,
      "ik_residual_m": max(float(tr["ik_residual_m"]) for tr in trajs),
    },
    traj_attrs=[{} for _ in range(n)],
    **arr,
  )


def attitude_reference(
  params, gyro: np.ndarray, acc: np.ndarray, mask: np.ndarray, dt: float, init_quat=None, n_init: int = 1
):
  """Mahony's filter (:mod:`estimator.attitude`) as a literal float64 NumPy loop over one
  trajectory: gyro, acc (T, 3), mask (T,); without ``init_quat`` the tilt of the mean specific
  force of the valid ones among the first ``n_init`` samples, yaw 0. Returns quat (T, 4),
  gyro_bias (T, 3)."""
  k_p, k_i, gate, g = (float(np.asarray(getattr(params, k))) for k in ("k_p", "k_i", "acc_gate_mps2", "gravity_mps2"))
  gyro, acc = np.asarray(gyro, np.float64), np.asarray(acc, np.float64)
  if init_quat is None:
    first = np.asarray(mask[:n_init], bool)
    a = acc[:n_init][first].mean(0) if first.any() else acc[0]
    roll, pitch = np.arctan2(a[1], a[2]), np.arctan2(-a[0], np.hypot(a[1], a[2]))
    q = rotations.rpy_to_quat_np(np.array([roll, pitch, 0.0]))
  else:
    q = np.asarray(init_quat, np.float64).copy()
  b = np.zeros(3)
  T = gyro.shape[0]
  qs, bs = np.zeros((T, 4)), np.zeros((T, 3))
  for t in range(T):
    if mask[t]:
      v_hat = rotations.quat_to_mat_np(q).T @ np.array([0.0, 0.0, 1.0])
      n = np.linalg.norm(acc[t])
      w_acc = min(max(1.0 - abs(n - g) / gate, 0.0), 1.0) if gate > 0 else 1.0
      e = w_acc * np.cross(acc[t] / n, v_hat)
      w = gyro[t] - b + k_p * e
      th = np.linalg.norm(w * dt)
      dq = np.concatenate([[np.cos(th / 2)], np.sin(th / 2) * (w * dt) / th]) if th > 0 else np.array([1.0, 0, 0, 0])
      q = rotations.quat_mul_np(q, dq)
      q = q / np.linalg.norm(q)
      b = b - k_i * e * dt
    qs[t], bs[t] = q, b
  return qs, bs
