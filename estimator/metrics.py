"""Accuracy and consistency metrics of an estimate against a dataset's ground truth (NumPy).

Ours: velocity RMSE, height error, NEES/NIS with their chi2 bands. The field's trajectory
metrics: ATE (RMSE of positions after a rigid SE(3) Umeyama alignment, and after a
translation-only alignment of the start points), RPE per travelled distance, start->end
displacement drift as % of path and yaw drift. Written here rather than called from ``evo`` so
that replay needs no extra run-time dependency; ``tests/test_estimator_metrics.py`` shows they
equal ``evo``'s on the same trajectories.

Frames: the filter's world frame has its horizontal origin at the base's start and, on a real
robot, its yaw at the start heading; the truth's world (a motion-capture room) may differ by a
yaw and a translation. Files say so with ``truth_world_aligned`` False; the estimate is then
put in the truth's frame by the *initial* pose only (start heading from the truth's first
orientation, start point), never by a fit over the trajectory, so drift and yaw drift are not
flattered. Heights are absolute in both. NEES uses the full state error (base position and
velocity, every foot) and is reported only where the truth has all of it.

Bands: ``nis_mean`` is the NIS per degree of freedom over all in-contact rows and steps; the
innovations of a consistent filter are white, so its 95 % band is chi2(n)/n with n the total
degrees of freedom. ``nees_mean`` is the mean NEES over all valid steps; estimation errors are
correlated in time, so its band treats only the trajectories as independent: chi2(d N)/N for N
trajectories with d state dimensions (wide for small N).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

RPE_DELTA_M = 1.0  # RPE segment length (m of travelled truth path)


# ---- the field's trajectory metrics (one trajectory, (T, 3) positions, (T, 4) wxyz quats) ----
def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False):
  """Least-squares ``R, t, c`` with ``dst ~ c R src + t`` (Umeyama 1991); src, dst (T, 3)."""
  src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
  mu_s, mu_d = src.mean(0), dst.mean(0)
  xs, xd = src - mu_s, dst - mu_d
  cov = xd.T @ xs / src.shape[0]
  u, d, vt = np.linalg.svd(cov)
  S = np.eye(3)
  if np.linalg.det(u) * np.linalg.det(vt) < 0:
    S[2, 2] = -1.0
  R = u @ S @ vt
  c = float(np.trace(np.diag(d) @ S) / (xs**2).sum(-1).mean()) if with_scale else 1.0
  return R, mu_d - c * R @ mu_s, c


def ate(est_pos: np.ndarray, true_pos: np.ndarray, align: str = "se3") -> float:
  """Absolute trajectory error (m): RMSE of positions (T, 3) after ``align``:
  ``"se3"`` (rotation + translation by Umeyama, no scale: evo_ape ``--align``),
  ``"origin"`` (translation only, start points made to coincide), ``"none"``."""
  est_pos, true_pos = np.asarray(est_pos, np.float64), np.asarray(true_pos, np.float64)
  if align == "se3":
    R, t, _ = umeyama(est_pos, true_pos)
    est_pos = est_pos @ R.T + t
  elif align == "origin":
    est_pos = est_pos - est_pos[0] + true_pos[0]
  elif align != "none":
    raise ValueError(f"align={align!r}: expected se3 | origin | none")
  return float(np.sqrt(((est_pos - true_pos) ** 2).sum(-1).mean()))


def path_length(pos: np.ndarray, horizontal: bool = False) -> float:
  """Travelled distance (m) along (T, 3) positions."""
  d = np.diff(np.asarray(pos, np.float64)[:, : 2 if horizontal else 3], axis=0)
  return float(np.linalg.norm(d, axis=-1).sum())


def _mat(quat_wxyz: np.ndarray) -> np.ndarray:
  q = np.asarray(quat_wxyz, np.float64)
  return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def yaw(quat_wxyz: np.ndarray) -> np.ndarray:
  """Heading (rad) of world<-body quaternions (..., 4): the body x axis' azimuth."""
  R = _mat(quat_wxyz)
  return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def rpe(
  est_pos: np.ndarray,
  true_pos: np.ndarray,
  est_quat: np.ndarray | None = None,
  true_quat: np.ndarray | None = None,
  delta_m: float = RPE_DELTA_M,
) -> dict:
  """Relative pose error over segments of ``delta_m`` of travelled truth path (evo_rpe
  ``--delta D --delta_unit m``, translation part, consecutive segments).

  Segment i->j: ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` with Q truth, P estimate; the error is
  ``|t(E)|``. Without orientations the poses are positions only (identity rotations).
  Returns rmse/mean (m), ``pct`` (rmse as % of ``delta_m``) and the number of segments.
  """
  est_pos, true_pos = np.asarray(est_pos, np.float64), np.asarray(true_pos, np.float64)
  T = est_pos.shape[0]
  Re = np.broadcast_to(np.eye(3), (T, 3, 3)) if est_quat is None else _mat(est_quat)
  Rt = np.broadcast_to(np.eye(3), (T, 3, 3)) if true_quat is None else _mat(true_quat)
  step = np.linalg.norm(np.diff(true_pos, axis=0), axis=-1)
  ids, acc = [0], 0.0
  for k in range(1, T):  # evo's consecutive pairs: restart the count at each accepted pose
    acc += step[k - 1]
    if acc >= delta_m:
      ids.append(k)
      acc = 0.0
  errs = []
  for i, j in itertools.pairwise(ids):  # t(E) = R(Q_rel)^T (t(P_rel) - t(Q_rel))
    dq_R, dq_t = Rt[i].T @ Rt[j], Rt[i].T @ (true_pos[j] - true_pos[i])
    dp_t = Re[i].T @ (est_pos[j] - est_pos[i])
    errs.append(np.linalg.norm(dq_R.T @ (dp_t - dq_t)))
  errs = np.asarray(errs)
  if errs.size == 0:
    return {"rmse_m": float("nan"), "mean_m": float("nan"), "pct": float("nan"), "segments": 0, "delta_m": delta_m}
  rmse = float(np.sqrt((errs**2).mean()))
  return {
    "rmse_m": rmse,
    "mean_m": float(errs.mean()),
    "pct": 100 * rmse / delta_m,
    "segments": int(errs.size),
    "delta_m": delta_m,
  }


def drift_pct(est_pos: np.ndarray, true_pos: np.ndarray, horizontal: bool = True) -> float:
  """Start->end displacement error as % of the truth's path length: ``100 |(p_T - p_0)_est -
  (p_T - p_0)_true| / path``. It needs no time alignment between start and end, and on a closed
  loop it is the loop-closure error. ``horizontal``: x, y only (heights are anchored by contact)."""
  k = 2 if horizontal else 3
  e, t = np.asarray(est_pos, np.float64)[:, :k], np.asarray(true_pos, np.float64)[:, :k]
  err = np.linalg.norm((e[-1] - e[0]) - (t[-1] - t[0]))
  return float(100 * err / max(path_length(true_pos, horizontal), 1e-9))


def yaw_drift_deg(est_quat: np.ndarray, true_quat: np.ndarray) -> float:
  """Heading change error start->end (deg): ``wrap((yaw_T - yaw_0)_est - (yaw_T - yaw_0)_true)``
  with the heading changes unwrapped along the trajectory (a loop turns 2π)."""
  ye, yt = np.unwrap(yaw(est_quat)), np.unwrap(yaw(true_quat))
  d = (ye[-1] - ye[0]) - (yt[-1] - yt[0])
  return float(np.degrees(d))


def align_to_truth(pos: np.ndarray, quat: np.ndarray | None, true_pos: np.ndarray, true_quat: np.ndarray | None):
  """The estimate (T, 3), (T, 4) in the truth's world by its initial pose: rotated about z by
  the start-heading difference, translated so that the start points coincide."""
  dyaw = 0.0 if quat is None or true_quat is None else float(yaw(true_quat[0]) - yaw(quat[0]))
  c, s = np.cos(dyaw), np.sin(dyaw)
  Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
  p = (np.asarray(pos, np.float64) - pos[0]) @ Rz.T + true_pos[0]
  q = None
  if quat is not None:
    rz = Rotation.from_euler("z", dyaw)
    q = (rz * Rotation.from_quat(np.asarray(quat, np.float64)[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
  return p, q, Rz


def in_truth_frame(pos, quat, true_pos, true_quat, same_world: bool):
  """The estimate's positions (T, 3) and orientations (T, 4) | None in the truth's frame, and the
  rotation used: in the same world (simulation) only the filter's horizontal origin moves to the
  truth's start; otherwise :func:`align_to_truth` (start pose)."""
  if same_world:
    return pos + np.array([true_pos[0, 0], true_pos[0, 1], 0.0]), quat, np.eye(3)
  return align_to_truth(pos, quat, true_pos, true_quat)


def truth_state(batch) -> np.ndarray:
  """(B, T, 6 + 3N) true (p, v, p_foot_1..N) in the filter's frame (horizontal origin at the start)."""
  off = np.zeros((batch.true_pos.shape[0], 1, 3))
  off[:, 0, :2] = np.asarray(batch.true_pos)[:, 0, :2]
  p = np.asarray(batch.true_pos, np.float64) - off
  feet = np.asarray(batch.true_foot_pos, np.float64) - off[:, :, None, :]
  return np.concatenate([p, np.asarray(batch.true_vel, np.float64), feet.reshape(*feet.shape[:2], -1)], axis=-1)


def _nees(err: np.ndarray, P_axes: np.ndarray) -> np.ndarray:
  """err (..., 3K), P_axes (..., 3, K, K) -> (...,) NEES, using the per-axis block structure
  (state (p, v, p_foot_1..N), K = 2 + N, axis c holds components c, c + 3, ...)."""
  out = np.zeros(err.shape[:-1])
  for c in range(3):
    e = err[..., c::3]
    out += np.einsum("...i,...i->...", e, np.linalg.solve(P_axes[..., c, :, :], e[..., None])[..., 0])
  return out


def _rms(a: np.ndarray) -> float:
  return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def per_trajectory(
  batch,
  x: np.ndarray,
  P_axes: np.ndarray | None = None,
  nis: np.ndarray | None = None,
  nis_dof: np.ndarray | None = None,
  quat: np.ndarray | None = None,
  rpe_delta_m: float = RPE_DELTA_M,
) -> list:
  """Metrics of each trajectory: list of dicts (sums kept so that :func:`combine` is exact).

  x (B, T, 6 + 3N) the filter's state (p, v, p_foot_1..N) world frame; P_axes (B, T, 3, K, K);
  nis, nis_dof (B, T); quat (B, T, 4) estimated orientation wxyz (default: the orientation
  stream, when the file has one).
  """
  if quat is None and batch.meta.get("has_orientation", True):
    quat = batch.imu_quat
  aligned = bool(batch.meta.get("truth_world_aligned", True))
  x = np.asarray(x, np.float64)
  mask = np.asarray(batch.mask, bool)
  has_tq = "truth/base_quat" in batch.meta.get("truth_channels", ["truth/base_quat"])
  out = []
  for b in range(x.shape[0]):
    m = mask[b]
    n = int(m.sum())
    pt = np.asarray(batch.true_pos[b], np.float64)[m]
    qt = np.asarray(batch.true_quat[b], np.float64)[m] if has_tq else None
    qe = None if quat is None else np.asarray(quat[b], np.float64)[m]
    pe, ve = x[b, m, 0:3], x[b, m, 3:6]
    pa, qa, Rz = in_truth_frame(pe, qe, pt, qt, aligned)
    ev = ve @ Rz.T - np.asarray(batch.true_vel[b], np.float64)[m]
    ev = ev[np.all(np.isfinite(ev), -1)]
    ez = pa[:, 2] - pt[:, 2]
    d = {
      "name": batch.names[b] if getattr(batch, "names", None) else str(b),
      "steps": n,
      "vel_n": int(ev.shape[0]),
      "vel_sq_sum": (ev**2).sum(0).tolist(),
      "vel_rmse_mps": {
        **dict(zip("xyz", [_rms(ev[:, i]) for i in range(3)])),
        "norm": float(np.sqrt((ev**2).sum(-1).mean())) if ev.size else float("nan"),
      },
      "distance_m": path_length(pt, horizontal=True),
      "distance_3d_m": path_length(pt),
      "distance_est_m": path_length(pa, horizontal=True),
      "end_horizontal_error_m": float(np.linalg.norm(pa[-1, :2] - pt[-1, :2])),
      "drift_pct": drift_pct(pa, pt),
      "drift_3d_pct": drift_pct(pa, pt, horizontal=False),
      "ate_m": ate(pe, pt, "se3"),
      "ate_origin_m": ate(pa, pt, "none"),
      "rpe": rpe(pa, pt, qa, qt, rpe_delta_m),
      "yaw_drift_deg": yaw_drift_deg(qe, qt) if qe is not None and qt is not None else float("nan"),
      "z_error_m": _rms(ez),
      "z_sq_sum": float(np.sum(ez**2)),
    }
    feet = x[b, m, 6:].reshape(n, -1, 3)
    feet_a = (feet - pe[:, None]) @ Rz.T + pa[:, None]  # in the truth's frame, like pa
    err = np.concatenate(
      [
        pa - pt,
        ve @ Rz.T - np.asarray(batch.true_vel[b], np.float64)[m],
        (feet_a - np.asarray(batch.true_foot_pos[b], np.float64)[m]).reshape(n, -1),
      ],
      -1,
    )
    if P_axes is not None and np.all(np.isfinite(err)):
      nees = _nees(err, np.asarray(P_axes[b], np.float64)[m])
      d["nees_sum"] = float(nees.sum())
      d["nees_mean"] = float(nees.mean())
      d["nees_dof"] = int(err.shape[-1])
    if nis is not None:
      d["nis_sum"] = float(np.asarray(nis[b], np.float64)[m].sum())
      d["nis_dof"] = float(np.asarray(nis_dof[b], np.float64)[m].sum())
      d["nis_mean"] = d["nis_sum"] / max(d["nis_dof"], 1.0)
    out.append(d)
  return out


def combine(rows: list) -> dict:
  """Overall metrics from :func:`per_trajectory` rows (step-weighted), with the chi2 bands."""
  steps = sum(r["steps"] for r in rows)
  nv = sum(r["vel_n"] for r in rows)
  vs = np.sum([r["vel_sq_sum"] for r in rows], axis=0)
  rms = lambda sq: float(np.sqrt(sq / nv)) if nv else float("nan")
  mean = lambda k: float(np.mean([r[k] for r in rows]))
  out = {
    "trajectories": len(rows),
    "steps": steps,
    "vel_rmse_mps": {**dict(zip("xyz", [rms(v) for v in vs])), "norm": rms(vs.sum())},
    "drift_pct": mean("drift_pct"),
    "drift_pct_max": float(np.max([r["drift_pct"] for r in rows])),
    "drift_3d_pct": mean("drift_3d_pct"),
    "ate_m": float(np.sqrt(np.sum([r["steps"] * r["ate_m"] ** 2 for r in rows]) / steps)),
    "ate_origin_m": float(np.sqrt(np.sum([r["steps"] * r["ate_origin_m"] ** 2 for r in rows]) / steps)),
    "rpe_pct": mean_rpe(rows),
    "yaw_drift_deg": mean("yaw_drift_deg"),
    "yaw_drift_abs_max_deg": float(np.max(np.abs([r["yaw_drift_deg"] for r in rows]))),
    "distance_m": float(np.sum([r["distance_m"] for r in rows])),
    "path_scale": float(
      np.sum([r["distance_est_m"] for r in rows]) / max(np.sum([r["distance_m"] for r in rows]), 1e-9)
    ),
    "z_error_m": float(np.sqrt(np.sum([r["z_sq_sum"] for r in rows]) / steps)),
    "metric_notes": {
      "drift_pct": "100 |horizontal start->end displacement error| / horizontal truth path (mean over trajectories)",
      "ate_m": "position RMSE after an SE(3) Umeyama alignment (no scale), step-weighted over trajectories",
      "ate_origin_m": "position RMSE after aligning the start pose only (start point; start heading if the "
      "truth's world differs)",
      "rpe_pct": f"translation RPE RMSE per {rows[0]['rpe']['delta_m']:g} m of truth path, % (evo_rpe, segments)",
      "yaw_drift_deg": "start->end heading change error (mean over trajectories)",
      "path_scale": "estimated / true horizontal path length (a closed loop hides a scale error from drift_pct)",
    },
  }
  if all("nees_sum" in r for r in rows):
    n, dim = len(rows), rows[0]["nees_dof"]
    out["nees_mean"] = float(np.sum([r["nees_sum"] for r in rows]) / steps)
    out["nees_band95"] = (stats.chi2.ppf([0.025, 0.975], dim * n) / n).tolist()
    out["nees_dof"] = dim
  if all("nis_sum" in r for r in rows):
    dof = float(np.sum([r["nis_dof"] for r in rows]))
    out["nis_mean"] = float(np.sum([r["nis_sum"] for r in rows]) / max(dof, 1.0))
    out["nis_band95"] = (stats.chi2.ppf([0.025, 0.975], dof) / dof).tolist() if dof > 0 else None
    out["nis_note"] = "per degree of freedom (in-contact rows)"
  return out


def mean_rpe(rows: list) -> float:
  """RPE (% of segment length) pooled over every trajectory's segments."""
  seg = [(r["rpe"]["segments"], r["rpe"]["rmse_m"], r["rpe"]["delta_m"]) for r in rows if r["rpe"]["segments"]]
  if not seg:
    return float("nan")
  n = sum(s for s, _, _ in seg)
  return float(100 * np.sqrt(sum(s * e**2 for s, e, _ in seg) / n) / seg[0][2])


def vel_rmse(batch, x) -> float:
  """Overall velocity-error norm RMS (m/s) over the valid steps with velocity truth."""
  e = (np.asarray(x, np.float64)[..., 3:6] - np.asarray(batch.true_vel, np.float64))[np.asarray(batch.mask)]
  e = e[np.all(np.isfinite(e), -1)]
  return float(np.sqrt((e**2).sum(-1).mean()))
