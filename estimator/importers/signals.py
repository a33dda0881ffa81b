"""Signal conditioning for imported logs: time-stamp repair, resampling, differentiation, contact.

Written here on top of ``scipy.signal`` / ``scipy.interpolate`` because each step carries a
choice a user must be able to read:

- **Time stamps.** Duplicated stamps (loggers that write two rows per tick) keep the first row;
  a stamp earlier than its predecessor is an error (a clock reset or a merged file cannot be
  repaired blindly). Irregular stamps are resampled onto a uniform grid (the filter's step
  ``dt_s`` is one number) by linear interpolation of continuous channels.
- **Joint velocity** when the log has none: a Savitzky–Golay derivative on the uniform grid
  (``scipy.signal.savgol_filter(deriv=1)``): a local least-squares polynomial fit, zero phase
  (the replay is offline), exact for polynomials up to its order, and with a noise gain far below
  the central difference's (which amplifies encoder quantisation by 1/dt). ``central`` is offered
  for comparison. The window is given in seconds so it means the same at any rate.
- **Contact from force**: a per-foot bias (``auto``: the 5th percentile of the log, which falls in
  swing for any gait that lifts its feet) is removed, then a Schmitt trigger with two thresholds
  (on above ``on``, off below ``off``) so that sensor noise around one threshold does not chatter.
"""

from __future__ import annotations

import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation, Slerp


class SignalError(ValueError):
  """A log that cannot be conditioned; the message names the field."""


def repair_time(t: np.ndarray, field: str) -> np.ndarray:
  """Indices of the rows to keep: duplicates dropped (first kept); raises if time goes back."""
  t = np.asarray(t, np.float64)
  d = np.diff(t)
  if np.any(d < 0):
    i = int(np.argmax(d < 0)) + 1
    raise SignalError(f"{field}: time goes backwards at row {i} ({t[i]!r} after {t[i - 1]!r}); expected non-decreasing")
  return np.concatenate([[0], np.nonzero(d > 0)[0] + 1])


def uniform_grid(t: np.ndarray, rate_hz: float | None) -> tuple[np.ndarray, float]:
  """(grid (T,), dt_s): from the first stamp, at ``rate_hz`` (default: the median rate)."""
  dt = 1.0 / rate_hz if rate_hz else float(np.median(np.diff(t)))
  n = int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1
  return t[0] + dt * np.arange(n), dt


def interp(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
  """Linear interpolation of (M, ...) samples at ``t_src`` onto ``t_dst``."""
  flat = x.reshape(x.shape[0], -1)
  out = np.stack([np.interp(t_dst, t_src, flat[:, i]) for i in range(flat.shape[1])], -1)
  return out.reshape((t_dst.shape[0], *x.shape[1:]))


def slerp(t_src: np.ndarray, quat_wxyz: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
  """Spherical interpolation of (M, 4) wxyz quaternions onto ``t_dst`` (inside ``t_src``)."""
  r = Rotation.from_quat(np.asarray(quat_wxyz, np.float64)[:, [1, 2, 3, 0]])
  q = Slerp(t_src, r)(np.clip(t_dst, t_src[0], t_src[-1])).as_quat()[:, [3, 0, 1, 2]]
  return q * np.where(q[:, :1] < 0, -1.0, 1.0)  # one hemisphere (w >= 0)


def differentiate(x: np.ndarray, dt_s: float, method: str = "savgol", window_s: float = 0.03, order: int = 2):
  """d/dt of uniformly sampled (T, ...) ``x``: ``savgol`` (window ``window_s``, polynomial
  ``order``) or ``central`` (second-order central difference, one-sided at the ends)."""
  if method == "central":
    return np.gradient(x, dt_s, axis=0)
  if method != "savgol":
    raise SignalError(f"differentiator method={method!r}: expected savgol | central")
  w = int(round(window_s / dt_s)) | 1  # odd number of samples
  if w <= order:
    raise SignalError(
      f"differentiator window_s={window_s} is {w} samples at dt {dt_s} s; needs more than order={order}"
    )
  if w > x.shape[0]:
    raise SignalError(f"differentiator window_s={window_s} ({w} samples) is longer than the log ({x.shape[0]})")
  return signal.savgol_filter(x, w, order, deriv=1, delta=dt_s, axis=0, mode="interp")


def force_bias(force: np.ndarray, bias) -> np.ndarray:
  """Per-foot bias (N,) of (T, N) forces: ``"auto"`` the 5th percentile, or a number / list."""
  if isinstance(bias, str):
    if bias != "auto":
      raise SignalError(f"contact.bias={bias!r}: expected 'auto', a number or one number per foot")
    return np.percentile(force, 5, axis=0)
  b = np.broadcast_to(np.asarray(bias, np.float64), force.shape[1:])
  return np.array(b)


def schmitt(x: np.ndarray, on: float, off: float) -> np.ndarray:
  """(T, N) 0/1: 1 once ``x`` rises above ``on``, 0 once it falls below ``off`` (``off < on``);
  the first sample is in contact when above the midpoint."""
  if not off < on:
    raise SignalError(f"contact thresholds: off={off} must be below on={on} (hysteresis)")
  x = np.asarray(x, np.float64)
  out = np.zeros(x.shape, np.float64)
  state = x[0] > 0.5 * (on + off)
  for k in range(x.shape[0]):
    state = np.where(x[k] > on, True, np.where(x[k] < off, False, state))
    out[k] = state
  return out
