"""Time-align a ground truth that has no time stamps: its sample rate and start from the gyro.

Motion-capture exports often lose their clock. The truth's heading ``psi_k`` (from its
orientations) is sampled at an unknown rate ``r`` (Hz) from an unknown start ``t0`` on the log's
clock: ``t_k = t0 + k / r``. The gyro's body-z rate is the same yaw rate up to the tilt (within
1 % at a trot's few degrees of roll and pitch).

1. **Coarse, by yaw-rate correlation.** For each rate on a grid, the truth's yaw rate
   (``d psi / d k * r``) is resampled onto the log's step and cross-correlated (FFT, normalised)
   with the gyro's, both low-passed alike at ``cutoff_hz`` (zero phase; the turns of a walk are
   slow, the gait's yaw wobble is not what the truth resolves): the best (rate, start).
2. **Fine, by heading.** Least squares of ``psi_k = int(omega_z - b) (t_k) + c``
   over (r, t0, gyro z bias b, heading offset c). The heading integrates the rate, so no filter
   choice enters, and the time warp alone pins the rate.

Reported: ``rate_hz`` and ``t0_s`` with 1-sigma standard errors (from the Jacobian, white
residuals assumed, so optimistic), ``offset_s`` (``t0_s`` minus the log's first time),
``residual_deg`` (heading RMS over the overlap), ``gyro_z_bias_rad_s``, ``correlation`` (the
coarse step's normalised peak) and ``overlap_s``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import optimize, signal

from estimator import metrics


class Alignment(NamedTuple):
  rate_hz: float
  rate_std_hz: float
  t0_s: float
  t0_std_s: float
  offset_s: float
  residual_deg: float
  gyro_z_bias_rad_s: float
  correlation: float
  overlap_s: float


def _lowpass(x: np.ndarray, cutoff_hz: float, rate_hz: float) -> np.ndarray:
  b, a = signal.butter(2, min(cutoff_hz / (0.5 * rate_hz), 0.99))
  return signal.filtfilt(b, a, x)


def yaw_rate_per_sample(quat_wxyz: np.ndarray) -> np.ndarray:
  """(M - 1,) heading change between consecutive truth samples (rad), at k + 1/2."""
  return np.diff(np.unwrap(metrics.yaw(quat_wxyz)))


def estimate(
  t_s: np.ndarray,
  gyro: np.ndarray,
  quat_wxyz: np.ndarray,
  rate_bounds_hz: tuple[float, float] = (20.0, 250.0),
  rate_step_hz: float = 0.5,
  cutoff_hz: float = 0.5,
) -> Alignment:
  """Rate and start of truth orientations (M, 4) against a log's gyro (T, 3) rad/s at times (T,) s
  on a uniform grid. The truth must overlap the log for at least half its own duration."""
  t_s, gyro = np.asarray(t_s, np.float64), np.asarray(gyro, np.float64)
  dt = float(np.median(np.diff(t_s)))
  g = _lowpass(gyro[:, 2], cutoff_hz, 1.0 / dt)
  w = yaw_rate_per_sample(quat_wxyz)
  k = np.arange(w.shape[0]) + 0.5
  g0 = (g - g.mean()) / (np.linalg.norm(g - g.mean()) + 1e-12)
  best = (-np.inf, None, None)
  for r in np.arange(rate_bounds_hz[0], rate_bounds_hz[1] + 1e-9, rate_step_hz):
    s = _lowpass(w, cutoff_hz, r) * r
    tau = np.arange(0.0, (w.shape[0]) / r, dt)  # truth's own time axis on the log's step
    sr = np.interp(tau, k / r, s)
    sr = (sr - sr.mean()) / (np.linalg.norm(sr - sr.mean()) + 1e-12)
    c = signal.correlate(g0, sr, mode="full", method="fft")
    lags = signal.correlation_lags(g0.shape[0], sr.shape[0], mode="full")
    # demand an overlap of at least half of the shorter signal
    ov = np.minimum(g0.shape[0], lags + sr.shape[0]) - np.maximum(0, lags)
    c = np.where(ov >= 0.5 * min(g0.shape[0], sr.shape[0]), c, -np.inf)
    i = int(np.argmax(c))
    if c[i] > best[0]:
      best = (c[i], r, t_s[0] + lags[i] * dt)

  corr, r0, t00 = best
  # fine: heading least squares
  psi = np.unwrap(metrics.yaw(quat_wxyz))
  yg = np.concatenate([[0.0], np.cumsum(0.5 * (gyro[1:, 2] + gyro[:-1, 2]) * np.diff(t_s))])
  kk = np.arange(psi.shape[0])

  def inside(r, t0):
    tk = t0 + kk / r
    return tk, (tk >= t_s[0]) & (tk <= t_s[-1])

  # a fixed support, kept clear of the log's ends, so that the cost is smooth in (r, t0)
  margin = max(0.5, 0.02 * (t_s[-1] - t_s[0]))
  tk0 = t00 + kk / r0
  ins0 = (tk0 >= t_s[0] + margin) & (tk0 <= t_s[-1] - margin)

  def resid(p):
    r, t0, b, c = p
    tk = np.clip(t0 + kk[ins0] / r, t_s[0], t_s[-1])
    return np.interp(tk, t_s, yg) - b * (tk - t_s[0]) + c - psi[ins0]

  c0 = float(np.mean(-resid([r0, t00, 0.0, 0.0])))
  sol = optimize.least_squares(
    resid, [r0, t00, 0.0, c0], x_scale=[1.0, 0.01, 1e-3, 0.1], diff_step=1e-7, xtol=1e-12, ftol=1e-12, gtol=1e-12
  )
  r, t0, b, _ = (float(v) for v in sol.x)
  e = sol.fun
  dof = max(e.size - 4, 1)
  try:
    cov = np.linalg.inv(sol.jac.T @ sol.jac) * float(e @ e) / dof
    std = np.sqrt(np.diag(cov))
  except np.linalg.LinAlgError:
    std = np.full(4, np.nan)
  tk, ins = inside(r, t0)
  return Alignment(
    rate_hz=r,
    rate_std_hz=float(std[0]),
    t0_s=t0,
    t0_std_s=float(std[1]),
    offset_s=t0 - float(t_s[0]),
    residual_deg=float(np.degrees(np.sqrt(np.mean(e**2)))),
    gyro_z_bias_rad_s=b,
    correlation=float(corr),
    overlap_s=float(tk[ins][-1] - tk[ins][0]),
  )
