"""Attitude without an orientation stream: Mahony's filter on a log's gyro + accelerometer, and the
KF's velocity with that attitude beside the KF with the log's orientation stream.

    python bench/attitude_accuracy.py [--data examples/biped_small.h5] [--json out.json]

For every trajectory of the dataset (which must have ground truth): the orientation is estimated
from ``gyro`` and ``acc`` alone (:func:`estimator.attitude.estimate_attitude`; the roll and pitch
start from the mean specific force over the first ``--init-window-s``, where a walking start's
accelerations average out over whole strides, the heading from the truth's first sample, because
without a magnetometer the heading is a free choice), then the KF (``cheetah`` preset with the
rolling-foot correction) runs with that orientation in place of ``imu_quat``. Rows:

* roll / pitch RMS error (deg, over all valid steps) against ``true_quat``;
* yaw drift per minute (deg/min): the least-squares slope of the unwrapped heading error, mean of
  its absolute value over the trajectories, and its maximum (the logs are short: the slope is the
  figure, not the end-point error); without a magnetometer yaw drifts with the gyro's bias about
  the vertical, which no accelerometer observes;
* the KF's velocity RMSE (m/s, norm) and start->end drift (% of the horizontal path).

Figures depend on the gains (defaults, chosen a priori, not tuned on this log) and on the log's
sensor noise (``meta['noise']``: gyro bias, its random walk, accelerometer noise).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from estimator import attitude as A
from estimator import data as D
from estimator import filter as F
from estimator import metrics as M
from toolkit import rotations


def attitude_errors(quat: np.ndarray, true_quat: np.ndarray, mask: np.ndarray, dt_s: float) -> dict:
  """Roll/pitch RMS (deg) and yaw drift (deg/min, mean |slope|) of (B, T, 4) against the truth."""
  e = rotations.quat_to_rpy_np(quat) - rotations.quat_to_rpy_np(true_quat)
  e[..., :2] = rotations.wrap_angle(e[..., :2])
  m = np.asarray(mask, bool)
  slopes = []
  for b in range(quat.shape[0]):
    yaw_err = np.unwrap(e[b, m[b], 2])
    t = np.arange(yaw_err.size) * dt_s
    slopes.append(np.polyfit(t, np.degrees(yaw_err), 1)[0] * 60.0)
  return {
    "roll_rms_deg": float(np.degrees(np.sqrt(np.mean(e[..., 0][m] ** 2)))),
    "pitch_rms_deg": float(np.degrees(np.sqrt(np.mean(e[..., 1][m] ** 2)))),
    "yaw_drift_deg_per_min": float(np.mean(np.abs(slopes))),
    "yaw_drift_deg_per_min_max": float(np.max(np.abs(slopes))),
  }


def kf_errors(batch) -> dict:
  """Velocity RMSE (m/s) and mean start->end horizontal drift (% of path) of the KF on ``batch``."""
  est = F.run_filter(F.cheetah_defaults(roll_radius_m=0.03), batch)
  x = np.asarray(est.x, np.float64)
  drift = []
  for b in range(x.shape[0]):
    L = int(batch.lengths[b])
    drift.append(M.drift_pct(x[b, :L, 0:3], np.asarray(batch.true_pos[b, :L], np.float64)))
  return {"vel_rmse_mps": M.vel_rmse(batch, x), "drift_pct": float(np.mean(drift))}


def _yaw_only(q: np.ndarray) -> np.ndarray:
  yaw = rotations.quat_to_rpy_np(q)[..., 2]
  return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], -1)


def run(data: str, settings: dict[str, A.AttitudeParams], init_window_s: float = 1.0) -> list[dict]:
  batch = D.load(data)
  if not batch.has_truth:
    raise ValueError(f"{data}: no ground truth (true_quat, true_vel) to score against")
  dt = float(batch.meta.get("dt_s", 1e-3))
  rows = []
  if batch.meta.get("has_orientation", True):
    rows.append(
      {
        "attitude": "orientation stream (the log's imu_quat)",
        **attitude_errors(batch.imu_quat, batch.true_quat, batch.mask, dt),
        **kf_errors(batch),
      }
    )
  # the heading from the truth's first sample, the tilt as fill_orientation starts it
  n_init = max(1, round(init_window_s / dt))
  tilt0 = jax.vmap(lambda a, m: A.initial_tilt(a, m, n_init))(jnp.asarray(batch.acc), jnp.asarray(batch.mask))
  init = rotations.quat_mul_np(_yaw_only(np.asarray(batch.true_quat[:, 0], np.float64)), np.asarray(tilt0, np.float64))
  for name, p in settings.items():
    filled = A.fill_orientation(batch, p, init_quat=init, init_window_s=init_window_s)
    rows.append(
      {
        "attitude": name,
        **attitude_errors(filled.imu_quat, batch.true_quat, batch.mask, dt),
        **kf_errors(filled),
      }
    )
  return rows


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--data", default="examples/biped_small.h5", help="HDF5 dataset with ground truth")
  ap.add_argument("--init-window-s", type=float, default=1.0, help="initial tilt from the mean specific force over, s")
  ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
  a = ap.parse_args(argv)
  d = A.default_params()
  settings = {
    f"Mahony, k_p {float(d.k_p):g} /s, k_i {float(d.k_i):g} /s² (defaults)": d,
    "Mahony, k_p 1 /s, k_i 0.25 /s² (faster tilt correction)": A.default_params(k_p=1.0, k_i=0.25),
    "Mahony without bias estimation (k_i 0)": A.default_params(k_i=0.0),
    "gyro integration only (k_p = k_i = 0)": A.default_params(k_p=0.0, k_i=0.0),
  }
  rows = run(a.data, settings, a.init_window_s)
  b = D.load(a.data)
  print(f"data: {a.data} ({b.mask.shape[0]} x {b.mask.shape[1] * float(b.meta.get('dt_s', 1e-3)):g} s)")
  print("\n| attitude | roll RMS | pitch RMS | yaw drift (mean / max) | KF velocity RMSE | KF drift |")
  print("|---|---|---|---|---|---|")
  for r in rows:
    print(
      f"| {r['attitude']} | {r['roll_rms_deg']:.3f}° | {r['pitch_rms_deg']:.3f}° | "
      f"{r['yaw_drift_deg_per_min']:.2f} / {r['yaw_drift_deg_per_min_max']:.2f} °/min | "
      f"{r['vel_rmse_mps']:.4f} m/s | {r['drift_pct']:.2f} % of path |"
    )
  if a.json:
    with open(a.json, "w") as fh:
      json.dump(rows, fh, indent=1)
  return rows


if __name__ == "__main__":
  main()
