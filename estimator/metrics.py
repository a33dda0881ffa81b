"""Accuracy and consistency metrics of an estimate against a dataset's ground truth (NumPy).

Frames: the filter's world frame has its horizontal origin at the base's start (it has no way
to know the absolute position), so the truth is shifted by its own initial horizontal position
before comparing; heights are absolute. NEES uses the full 12-state error (base position and
velocity, both feet; the feet's truth is the dataset's foot-sphere centres).

Bands: ``nis_mean`` is the NIS per degree of freedom over all in-contact rows and steps; the
innovations of a consistent filter are white, so its 95 % band is chi2(n)/n with n the total
degrees of freedom. ``nees_mean`` is the mean 12-dof NEES over all valid steps; estimation
errors are correlated in time, so its band treats only the trajectories as independent:
chi2(12 N)/N for N trajectories (wide for small N).
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def truth_state(batch) -> np.ndarray:
  """(B, T, 12) true (p, v, p_l, p_r) in the filter's frame (horizontal origin at the start)."""
  off = np.zeros((batch.true_pos.shape[0], 1, 3))
  off[:, 0, :2] = np.asarray(batch.true_pos)[:, 0, :2]
  p = np.asarray(batch.true_pos, np.float64) - off
  feet = np.asarray(batch.true_foot_pos, np.float64) - off[:, :, None, :]
  return np.concatenate([p, np.asarray(batch.true_vel, np.float64), feet[..., 0, :], feet[..., 1, :]], axis=-1)


def _nees(err: np.ndarray, P_axes: np.ndarray) -> np.ndarray:
  """err (..., 12), P_axes (..., 3, 4, 4) -> (...,) NEES, using the per-axis block structure."""
  out = np.zeros(err.shape[:-1])
  for c in range(3):
    e = err[..., c::3]  # (p, v, p_l, p_r) of axis c
    out += np.einsum("...i,...i->...", e, np.linalg.solve(P_axes[..., c, :, :], e[..., None])[..., 0])
  return out


def per_trajectory(
  batch,
  x: np.ndarray,
  P_axes: np.ndarray | None = None,
  nis: np.ndarray | None = None,
  nis_dof: np.ndarray | None = None,
) -> list:
  """Metrics of each trajectory: list of dicts (sums kept so that :func:`combine` is exact)."""
  truth = truth_state(batch)
  x = np.asarray(x, np.float64)
  mask = np.asarray(batch.mask, bool)
  err = x - truth
  out = []
  for b in range(x.shape[0]):
    m = mask[b]
    n = int(m.sum())
    last = int(np.nonzero(m)[0][-1])
    ev = err[b, m, 3:6]
    path = np.sum(np.linalg.norm(np.diff(truth[b, m, :2], axis=0), axis=-1))
    d = {
      "name": batch.names[b] if getattr(batch, "names", None) else str(b),
      "steps": n,
      "vel_sq_sum": (ev**2).sum(0).tolist(),
      "vel_rmse_mps": {
        **dict(zip("xyz", np.sqrt((ev**2).mean(0)).tolist())),
        "norm": float(np.sqrt((ev**2).sum(-1).mean())),
      },
      "distance_m": float(path),
      "end_horizontal_error_m": float(np.linalg.norm(err[b, last, :2])),
      "drift_pct": float(100 * np.linalg.norm(err[b, last, :2]) / max(path, 1e-9)),
      "z_error_m": float(np.sqrt(np.mean(err[b, m, 2] ** 2))),
      "z_sq_sum": float(np.sum(err[b, m, 2] ** 2)),
    }
    if P_axes is not None:
      nees = _nees(err[b, m], np.asarray(P_axes[b], np.float64)[m])
      d["nees_sum"] = float(nees.sum())
      d["nees_mean"] = float(nees.mean())
    if nis is not None:
      d["nis_sum"] = float(np.asarray(nis[b], np.float64)[m].sum())
      d["nis_dof"] = float(np.asarray(nis_dof[b], np.float64)[m].sum())
      d["nis_mean"] = d["nis_sum"] / max(d["nis_dof"], 1.0)
    out.append(d)
  return out


def combine(rows: list) -> dict:
  """Overall metrics from :func:`per_trajectory` rows (step-weighted), with the chi2 bands."""
  steps = sum(r["steps"] for r in rows)
  vs = np.sum([r["vel_sq_sum"] for r in rows], axis=0)
  out = {
    "trajectories": len(rows),
    "steps": steps,
    "vel_rmse_mps": {**dict(zip("xyz", np.sqrt(vs / steps).tolist())), "norm": float(np.sqrt(vs.sum() / steps))},
    "drift_pct": float(np.mean([r["drift_pct"] for r in rows])),
    "drift_pct_max": float(np.max([r["drift_pct"] for r in rows])),
    "distance_m": float(np.sum([r["distance_m"] for r in rows])),
    "z_error_m": float(np.sqrt(np.sum([r["z_sq_sum"] for r in rows]) / steps)),
  }
  if all("nees_sum" in r for r in rows):
    n = len(rows)
    out["nees_mean"] = float(np.sum([r["nees_sum"] for r in rows]) / steps)
    out["nees_band95"] = (stats.chi2.ppf([0.025, 0.975], 12 * n) / n).tolist()
    out["nees_dof"] = 12
  if all("nis_sum" in r for r in rows):
    dof = float(np.sum([r["nis_dof"] for r in rows]))
    out["nis_mean"] = float(np.sum([r["nis_sum"] for r in rows]) / max(dof, 1.0))
    out["nis_band95"] = (stats.chi2.ppf([0.025, 0.975], dof) / dof).tolist() if dof > 0 else None
    out["nis_note"] = "per degree of freedom (in-contact rows)"
  return out


def vel_rmse(batch, x) -> float:
  """Overall velocity-error norm RMS (m/s) over the valid steps."""
  e = (np.asarray(x, np.float64)[..., 3:6] - np.asarray(batch.true_vel, np.float64))[np.asarray(batch.mask)]
  return float(np.sqrt((e**2).sum(-1).mean()))
