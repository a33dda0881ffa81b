"""Replay a dataset through the filter in batch: the estimates, metrics, plots.

    python -m estimator.replay DATA.h5 [--filter kf|inekf] [--preset report|cheetah | --params FILE] [--out DIR]

``--filter kf`` (default) is the report's Kalman filter (:mod:`estimator.filter`), which takes the
orientation from the log's stream or from :mod:`estimator.attitude`; ``--filter inekf`` is the
contact-aided invariant EKF (:mod:`estimator.inekf`), which estimates the orientation itself from
the gyro (the stream, when there is one, only sets its first sample).

Any robot: the legs' kinematics come from the robot file the dataset embeds
(:func:`estimator.robot.from_meta`); a log without an orientation stream gets one from gyro +
accelerometer (:mod:`estimator.attitude`, ``--attitude``). Trajectories are read ``--chunk`` at a
time (bounded memory; a progress bar when there is more than one chunk); every chunk is padded to
the same (B, T grid) so the filter compiles once.

Writes, in ``--out`` (each file atomically: temp path + rename):

- ``estimates.h5`` — per trajectory: time, base position/velocity (world), orientation (wxyz
  world<-body, the one the filter used), feet (world), covariance diagonals of position, velocity
  and feet, NIS and its degrees of freedom (``--no-estimates`` to skip);
- ``metrics.json`` — per trajectory and overall: velocity RMSE, ``drift_pct`` (start->end
  displacement error, % of path), ``ate_m`` (SE(3)-aligned), ``ate_origin_m``, RPE per distance,
  ``yaw_drift_deg``, height error, NEES and NIS with their 95 % chi2 bands, filter steps/s;
- ``fig1.png`` (the report's Fig. 1: true vs estimated vx, vy, vz and the error), ``path.png``
  (the estimated and true paths seen from above, the estimate put in the truth's frame by its start
  pose) and, with ``--sweep``, ``sweep.png``/``sweep.json`` (the report's noise-level experiment).

Several processes (``--coordinator-address``, ``--num-processes``, ``--process-id``, or their
``JAX_*`` variables, or a SLURM step: :mod:`toolkit.distributed`) split the trajectories into
contiguous shards; each process reads only its shard, and process 0 writes the same files as one
process would, with the same metrics (docs/distributed.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence

import h5py
import jax
import matplotlib
import numpy as np
from tqdm import tqdm

from estimator import attitude as A
from estimator import data as D
from estimator import filter as F
from estimator import inekf as IE
from estimator import metrics as M
from estimator import smoother as S
from toolkit import distributed as dist
from toolkit import io, rotations


def _pyplot():
  """pyplot on the file-writing Agg backend, chosen when a plot is drawn (not at import: a notebook
  that imports this module keeps its inline backend)."""
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  return plt


SWEEP_R = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
SWEEP_Q = (0.1, 1.0, 10.0)


def _f(default, help_, shown=None):
  return dataclasses.field(default=default, metadata={"help": help_, "shown": shown})


@dataclasses.dataclass(frozen=True)
class ReplayConfig(dist.LaunchConfig):
  """Replay a dataset through the report's Kalman filter or the invariant EKF (any robot, N feet)."""

  data: str = _f("", "HDF5 dataset (estimator.data schema; import real logs with python -m estimator.importers)")
  filter: str = _f("kf", "kf (the report's Kalman filter) | inekf (the contact-aided invariant EKF)")
  params: str | None = _f(
    None,
    "JSON of filter parameters (kf: {'base': 'report'|'cheetah', field: value, ...}; inekf: {field: value, ...}); "
    "overrides --preset",
    "none",
  )
  preset: str = _f("cheetah", "kf parameters when --params is not given: report | cheetah (inekf: its defaults)")
  out: str | None = _f(None, "output folder", "runs/replay/<data stem>")
  names: str | None = _f(None, "comma-separated trajectory names to replay", "all")
  chunk: int = _f(64, "trajectories per chunk (bounds memory)")
  dtype: str = _f("float32", "float32 | float64")
  attitude: str = _f("auto", "orientation the filter uses: auto (the log's stream, else Mahony) | stream | mahony")
  attitude_k_p: float | None = _f(
    None, "Mahony proportional gain (tilt correction bandwidth), 1/s", f"{float(A.default_params().k_p):g}"
  )
  attitude_k_i: float | None = _f(None, "Mahony integral (gyro-bias) gain, 1/s^2", f"{float(A.default_params().k_i):g}")
  rpe_delta_m: float = _f(M.RPE_DELTA_M, "RPE segment length, m of travelled truth path")
  smoother: bool = _f(False, "also run the RTS smoother and report its error beside the filter's")
  sweep: bool = _f(False, "the report's noise-level experiment (R and Q scaled) on the first chunk")
  decimation: int = _f(1, "report §1.3.2: measurement only every N steps (1: every step)")
  decimation_mode: str = _f("update", "update | filter_dt (the report's literal bug)")
  estimates: bool = _f(True, "write estimates.h5 (positions, velocities, orientations, feet, covariance diagonals)")
  plots: bool = _f(True, "write fig1.png and path.png (and sweep.png with --sweep)")
  max_steps: int | None = _f(None, "truncate trajectories to this many steps (quick looks)", "no limit")


_TYPES = {"int": int, "float": float, "str": str, "int | None": int, "float | None": float, "str | None": str}


def build_parser() -> argparse.ArgumentParser:
  p = argparse.ArgumentParser(prog="python -m estimator.replay", description=__doc__.split("\n\n")[0])
  for f in sorted(dataclasses.fields(ReplayConfig), key=lambda f: f.name in dist.LAUNCH_FIELDS):  # launch last
    h = f.metadata["help"]
    if f.name == "data":
      p.add_argument("data", help=h)
    elif f.type in ("bool", bool):
      flag = ("--no-" if f.default else "--") + f.name.replace("_", "-")
      act = "store_false" if f.default else "store_true"
      h = f"{'turn off: ' if f.default else ''}{h} [default: {'on' if f.default else 'off'}]"
      p.add_argument(flag, dest=f.name, action=act, help=h)
    else:
      p.add_argument(
        "--" + f.name.replace("_", "-"),
        dest=f.name,
        type=_TYPES[str(f.type)],
        default=f.default,
        metavar=f.name.upper(),
        help=f"{h} [default: {f.metadata['shown'] or f.default}]".replace("%", "%%"),
      )
  return p


def _parse(argv) -> ReplayConfig:
  return ReplayConfig(**vars(build_parser().parse_args(argv)))


def _pad_batch(batch, B: int, T: int):
  """Pad a Batch to (B, T): extra steps and trajectories are masked copies of the last ones."""
  b0, t0 = batch.mask.shape
  out = {}
  for k, v in batch._asdict().items():
    if isinstance(v, np.ndarray) and v.ndim >= 2 and v.shape[:2] == (b0, t0):
      pad = [(0, B - b0), (0, T - t0)] + [(0, 0)] * (v.ndim - 2)
      v = np.pad(v, pad, mode="edge")
      if k == "mask":
        v[:, t0:] = False
        v[b0:] = False
      out[k] = v
  return batch._replace(**out)


def load_params(cfg: ReplayConfig):
  """The filter's parameters: ``--params`` JSON (a ``params`` key is unwrapped, as tune writes it),
  else ``--preset`` (kf) or the InEKF's defaults."""
  if cfg.filter not in ("kf", "inekf"):
    raise ValueError(f"--filter {cfg.filter!r}: expected kf or inekf")
  if cfg.params:
    with open(cfg.params) as fh:
      d = json.load(fh)
    d = d.get("params", d)
  else:
    d = {} if cfg.filter == "inekf" else {"base": cfg.preset}
  if cfg.filter == "inekf":
    if d.get("filter", "inekf") != "inekf":
      raise ValueError(f"--params {cfg.params}: parameters of the {d['filter']!r} filter, not the InEKF's")
    if cfg.decimation != 1 or cfg.decimation_mode != "update":
      raise ValueError("--decimation: the report's decimation experiment applies to --filter kf only")
    return IE.params_from_dict(d)
  if d.get("filter", "kf") != "kf":
    raise ValueError(f"--params {cfg.params}: parameters of the {d['filter']!r} filter; add --filter {d['filter']}")
  d = {k: v for k, v in d.items() if k != "filter"}
  if cfg.decimation != 1 or cfg.decimation_mode != "update":
    d = {**d, "decimation": cfg.decimation, "decimation_mode": cfg.decimation_mode}
  return F.params_from_dict(d)


def params_dict(params) -> dict:
  """JSON-able parameters of either filter."""
  return IE.params_to_dict(params) if isinstance(params, IE.InEKFParams) else F.params_to_dict(params)


def inekf_nees_rows(rows, batch, est, n: int, T: int) -> None:
  """Add the InEKF's NEES of (orientation, velocity, position) (9 dof, right-invariant error
  against ``P_base``) to each metrics row, where the truth has an orientation in the filter's world."""
  meta = batch.meta
  if not (
    bool(meta.get("truth_world_aligned", True)) and "truth/base_quat" in meta.get("truth_channels", ["truth/base_quat"])
  ):
    return
  Rt = rotations.quat_to_mat_np(np.asarray(batch.true_quat[:n, :T], np.float64))
  Re = rotations.quat_to_mat_np(np.asarray(est.quat[:n, :T], np.float64))
  xt = M.truth_state(batch)
  x = np.asarray(est.x[:n, :T], np.float64)
  P = np.asarray(est.P_base[:n, :T], np.float64)
  for b in range(n):
    m = np.asarray(batch.mask[b])
    err = IE.se3_error(Rt[b, m], xt[b, m, 3:6], xt[b, m, 0:3], Re[b, m], x[b, m, 3:6], x[b, m, 0:3])
    if not np.all(np.isfinite(err)):
      continue
    nees = np.einsum("ti,ti->t", err, np.linalg.solve(P[b, m], err[..., None])[..., 0])
    rows[b].update(nees_sum=float(nees.sum()), nees_mean=float(nees.mean()), nees_dof=9)


def _attitude_params(cfg: ReplayConfig):
  kw = {k: v for k, v in (("k_p", cfg.attitude_k_p), ("k_i", cfg.attitude_k_i)) if v is not None}
  return A.default_params(**kw)


def with_orientation(cfg: ReplayConfig, batch):
  """The batch with the orientation the filter will use (``--attitude``)."""
  if cfg.attitude not in ("auto", "stream", "mahony"):
    raise ValueError(f"--attitude {cfg.attitude!r}: expected auto | stream | mahony")
  has = bool(batch.meta.get("has_orientation", True))
  if cfg.attitude == "stream" and not has:
    raise ValueError(f"--attitude stream: {cfg.data} has no orientation stream (imu/quat); use auto or mahony")
  if cfg.attitude == "mahony" or not has:
    return A.fill_orientation(batch, _attitude_params(cfg))
  return batch._replace(meta={**batch.meta, "orientation_source": "stream"})


def _table(rows, overall, title):
  lines = [
    title,
    f"{'trajectory':<24}{'steps':>7}{'dist m':>8}{'|v| m/s':>9}{'drift %':>9}{'ATE m':>8}{'RPE %':>7}"
    f"{'yaw °':>7}{'z m':>8}{'NEES':>8}{'NIS':>7}",
  ]
  for r in [*rows, dict(overall, name="overall")]:
    rpe = r["rpe"]["pct"] if "rpe" in r else r.get("rpe_pct", float("nan"))
    lines.append(
      f"{r['name'][:23]:<24}{r['steps']:>7}{r['distance_m']:>8.2f}{r['vel_rmse_mps']['norm']:>9.4f}"
      f"{r['drift_pct']:>9.2f}{r['ate_m']:>8.3f}{rpe:>7.2f}{r['yaw_drift_deg']:>7.2f}"
      f"{r['z_error_m']:>8.4f}{r.get('nees_mean', float('nan')):>8.2f}{r.get('nis_mean', float('nan')):>7.3f}"
    )
  return "\n".join(lines)


def _fig1(path, t, true_v, est_v, smooth_v, title):
  plt = _pyplot()
  fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
  for i, name in enumerate("xyz"):
    a = ax.flat[i]
    a.plot(t, true_v[:, i], color="orange", lw=1.2, label="true")
    a.plot(t, est_v[:, i], color="tab:blue", lw=0.8, label="filter")
    if smooth_v is not None:
      a.plot(t, smooth_v[:, i], color="tab:green", lw=0.8, label="RTS smoother")
    a.set_ylabel(f"v{name} world (m/s)")
    a.legend(loc="upper right", fontsize=8)
  a = ax.flat[3]
  a.plot(t, np.linalg.norm(est_v - true_v, axis=-1), color="tab:red", lw=0.8, label="filter")
  if smooth_v is not None:
    a.plot(t, np.linalg.norm(smooth_v - true_v, axis=-1), color="tab:green", lw=0.8, label="smoother")
  a.set_ylabel("|v error| (m/s)")
  a.legend(loc="upper right", fontsize=8)
  for a in ax[1]:
    a.set_xlabel("t (s)")
  fig.suptitle(title)
  fig.tight_layout()
  io.write_atomic(path, ".png", lambda fh: fig.savefig(fh, dpi=110, format="png"))
  plt.close(fig)


def _path_plot(path, true_p, est_p, row, title):
  plt = _pyplot()
  fig, ax = plt.subplots(figsize=(6.5, 6.0))
  ax.plot(true_p[:, 0], true_p[:, 1], color="orange", lw=1.5, label="truth")
  ax.plot(est_p[:, 0], est_p[:, 1], color="tab:blue", lw=1.0, label="filter")
  ax.plot(*true_p[0, :2], "ko", ms=5, label="start")
  ax.plot(*true_p[-1, :2], "o", color="orange", ms=5, label="end (truth)")
  ax.plot(*est_p[-1, :2], "o", color="tab:blue", ms=5, label="end (filter)")
  ax.set_aspect("equal", adjustable="datalim")
  ax.set_xlabel("x (m)")
  ax.set_ylabel("y (m)")
  ax.grid(alpha=0.3)
  ax.legend(fontsize=8, loc="best")
  ax.set_title(
    f"{title}\ndrift {row['drift_pct']:.2f} % of {row['distance_m']:.2f} m, ATE {row['ate_m']:.3f} m, "
    f"yaw drift {row['yaw_drift_deg']:.1f}°",
    fontsize=9,
  )
  fig.tight_layout()
  io.write_atomic(path, ".png", lambda fh: fig.savefig(fh, dpi=110, format="png"))
  plt.close(fig)


def noise_sweep(params, batch, r_scales=SWEEP_R, q_scales=SWEEP_Q, dtype="float32", shard=None):
  """The report's noise-level experiment: velocity RMSE (m/s) with R (all rows) and Q (the IMU
  velocity and foot blocks) scaled. Params are traced leaves: one compile for the whole grid.
  ``shard``: as :func:`estimator.filter.run_filter`'s."""
  grid = []
  for qs in q_scales:
    for rs in r_scales:
      p = params.replace(
        r_pos=params.r_pos * rs,
        r_vel=params.r_vel * rs,
        r_height_l=params.r_height_l * rs,
        r_height_r=params.r_height_r * rs,
        q_vel=params.q_vel * qs,
        q_foot_l=params.q_foot_l * qs,
        q_foot_r=params.q_foot_r * qs,
      )
      est = F.run_filter(p, batch, dtype=dtype, shard=shard)
      grid.append({"r_scale": rs, "q_scale": qs, "vel_rmse_mps": M.vel_rmse(batch, est.x)})
  return grid


def _sweep_plot(path, grid, title):
  plt = _pyplot()
  fig, ax = plt.subplots(figsize=(6.5, 4.2))
  for qs in sorted({g["q_scale"] for g in grid}):
    pts = sorted((g["r_scale"], g["vel_rmse_mps"]) for g in grid if g["q_scale"] == qs)
    ax.plot(*zip(*pts), "o-", label=f"Q x {qs:g}")
  ax.set_xscale("log")
  ax.set_xlabel("R scale (x the preset's R)")
  ax.set_ylabel("velocity RMSE |v| (m/s)")
  ax.set_title(title, fontsize=10)
  ax.grid(alpha=0.3)
  ax.legend()
  fig.tight_layout()
  io.write_atomic(path, ".png", lambda fh: fig.savefig(fh, dpi=110, format="png"))
  plt.close(fig)


def _inekf_var(var: np.ndarray, n_feet: int) -> np.ndarray:
  """(B, T, D) InEKF covariance diagonal (phi, v, p, d_1..N, ...) -> (B, T, 2 + N, 3) as :func:`_diag`
  (position, velocity, feet; the right-invariant error's components, world axes)."""
  feet = var[..., 9 : 9 + 3 * n_feet].reshape(var.shape[:-1] + (n_feet, 3))
  return np.concatenate([var[..., None, 6:9], var[..., None, 3:6], feet], axis=-2)


def _diag(P_axes: np.ndarray) -> np.ndarray:
  """(B, T, 3, K, K) per-axis blocks -> (B, T, K, 3) variances of (p, v, foot_1..N) per axis."""
  return np.swapaxes(np.diagonal(P_axes, axis1=-2, axis2=-1), -1, -2)


class EstimatesWriter:
  """``estimates.h5`` beside metrics.json, written under a temporary name and renamed on close."""

  def __init__(self, path: str, attrs: dict):
    self.path = os.path.abspath(path)
    fd, self.tmp = tempfile.mkstemp(dir=os.path.dirname(self.path), prefix=".tmp-", suffix=".h5")
    os.close(fd)
    self.f = h5py.File(self.tmp, "w")
    for k, v in attrs.items():
      self.f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
    self.root = self.f.create_group("trajectories")

  def add(self, name: str, t, x, quat, var, nis, nis_dof, n_feet: int) -> None:
    """One trajectory's valid steps: x (T, 6 + 3N), quat (T, 4), var (T, 2 + N, 3)."""
    g = self.root.create_group(name)
    T = x.shape[0]
    put = lambda k, a: g.create_dataset(
      k, data=np.asarray(a, np.float32 if k != "time" else np.float64), compression="gzip"
    )
    put("time", t)
    put("base_pos", x[:, 0:3])
    put("base_vel", x[:, 3:6])
    put("base_quat", quat)
    put("foot_pos", x[:, 6:].reshape(T, n_feet, 3))
    put("var/base_pos", var[:, 0])
    put("var/base_vel", var[:, 1])
    put("var/foot_pos", var[:, 2:])
    put("nis", nis)
    put("nis_dof", nis_dof)

  def close(self) -> str:
    self.f.close()
    os.chmod(self.tmp, io.default_mode())
    os.replace(self.tmp, self.path)
    return self.path

  def abort(self) -> None:
    self.f.close()
    if os.path.exists(self.tmp):
      os.remove(self.tmp)


ESTIMATES_DOC = {
  "time": "(T,) s, the dataset's IMU time",
  "base_pos": "(T, 3) m, world (filter frame: horizontal origin at the start)",
  "base_vel": "(T, 3) m/s, world",
  "base_quat": "(T, 4) wxyz world<-body, the orientation the filter used (stream or Mahony)",
  "foot_pos": "(T, N, 3) m, world, order of /attrs foot_names",
  "var/base_pos": "(T, 3) m^2, posterior variance per world axis",
  "var/base_vel": "(T, 3) (m/s)^2",
  "var/foot_pos": "(T, N, 3) m^2",
  "nis": "(T,) normalised innovation squared of the in-contact rows",
  "nis_dof": "(T,) rows in nis",
}


def _replay_chunk(cfg: ReplayConfig, params, names_c, B: int, T_grid: int | None, shard, warm_up: bool):
  """Filter, metrics and estimates of one chunk of trajectories, padded to (B, T grid).

  Returns (part, first, T_grid): ``part`` what the writer needs of the chunk (metrics rows, the
  smoother's, estimates per trajectory, steps, filter seconds, and with ``warm_up`` the seconds of
  a first run, compile included, that the filter time leaves out), ``first`` (batch, x,
  x smoothed, quat) for the plots and the file attributes."""
  inekf = cfg.filter == "inekf"
  batch = D.load(cfg.data, names_c, max_steps=cfg.max_steps)
  if inekf:
    has = bool(batch.meta.get("has_orientation", True))
    src_ = "inekf (initial: " + ("the orientation stream" if has else "accelerometer tilt, yaw 0") + ")"
    batch = batch._replace(meta={**batch.meta, "orientation_source": src_})
  else:
    batch = with_orientation(cfg, batch)
  T = batch.mask.shape[1]
  T_grid = max(T_grid or 0, int(np.ceil(T / 1000.0) * 1000))
  padded = _pad_batch(batch, B, T_grid)
  run = IE.run_filter if inekf else F.run_filter
  compile_s = None
  if warm_up:
    t0 = time.perf_counter()
    jax.block_until_ready(run(params, padded, dtype=cfg.dtype, return_cov=True, shard=shard).x)
    compile_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  est = run(params, padded, dtype=cfg.dtype, return_cov=True, shard=shard)
  jax.block_until_ready(est.x)
  t_filter = time.perf_counter() - t0
  n = len(names_c)
  cut = lambda a, n=n, T=T: np.asarray(a)[:n, :T]
  x, nis, dof = cut(est.x), cut(est.nis), cut(est.nis_dof)
  if inekf:
    quat = cut(est.quat)
    rows = M.per_trajectory(batch, x, None, nis, dof, quat=quat, rpe_delta_m=cfg.rpe_delta_m)
    inekf_nees_rows(rows, batch, est, n, T)
  else:
    P = cut(est.P_axes)
    quat = np.asarray(batch.imu_quat)
    rows = M.per_trajectory(batch, x, P, nis, dof, quat=quat, rpe_delta_m=cfg.rpe_delta_m)
  estimates = []
  if cfg.estimates:
    var = _inekf_var(cut(est.var), batch.n_feet) if inekf else _diag(P)
    for b in range(n):
      m = np.asarray(batch.mask[b])
      estimates.append((batch.names[b], batch.t[b, m], x[b, m], quat[b, m], var[b, m], nis[b, m], dof[b, m]))
  xs, rows_s = None, []
  if cfg.smoother:
    _, sm = S.run_smoother(params, padded, dtype=cfg.dtype)
    xs = cut(sm.x)
    rows_s = M.per_trajectory(batch, xs, cut(sm.P_axes), quat=quat, rpe_delta_m=cfg.rpe_delta_m)
  part = {
    "rows": rows,
    "rows_s": rows_s,
    "estimates": estimates,
    "steps": int(batch.mask.sum()),
    "t_filter": t_filter,
    "compile_s": compile_s,
    "n_feet": batch.n_feet,
  }
  return part, (batch, x, xs, quat), T_grid


def _names(cfg: ReplayConfig) -> list[str]:
  """The trajectories to replay (the file's, or ``--names``), in name order."""
  names = D.trajectory_names(cfg.data)
  if cfg.names:
    want = [n.strip() for n in cfg.names.split(",") if n.strip()]
    unknown = [n for n in want if n not in names]
    if unknown:
      raise ValueError(f"--names: no trajectory {unknown[0]!r} in {cfg.data} (have {names[:5]})")
    names = want
  return names


def _check_split(n: int, n_proc: int) -> None:
  if n < n_proc:
    raise ValueError(
      f"{n} trajectories cannot be split over {n_proc} processes (each needs at least one): "
      f"run with at most {n} processes"
    )


def _estimates_writer(cfg: ReplayConfig, params, batch0, out: str) -> EstimatesWriter:
  return EstimatesWriter(
    os.path.join(out, "estimates.h5"),
    {
      "data": cfg.data,
      "params": params_dict(params),
      "foot_names": list(batch0.meta["foot_names"]),
      "base_frame": batch0.meta["base_frame"],
      "orientation_source": batch0.meta["orientation_source"],
      "datasets": ESTIMATES_DOC,
    },
  )


def replay(cfg: ReplayConfig) -> dict:
  """Replay ``cfg.data``; with several processes (:mod:`toolkit.distributed`) each filters its
  contiguous shard of the trajectories, chunk by chunk, every chunk padded to the one-process
  shape (min(chunk, all trajectories), the T grid); after each round of chunks the parts travel
  to every process (all-gather) and process 0 writes the estimates of the round, then the
  metrics of every trajectory in the one-process order, combined by :func:`estimator.metrics.combine`."""
  settings = dist.resolve(cfg)
  if settings is not None and settings.num_processes:  # refused before any process waits for the others
    _check_split(len(_names(cfg)), settings.num_processes)
  dist.initialize(settings)  # before any other JAX call
  if cfg.dtype not in ("float32", "float64"):
    raise ValueError(f"--dtype {cfg.dtype!r}: expected float32 or float64")
  if cfg.dtype == "float64":
    jax.config.update("jax_enable_x64", True)
  params = load_params(cfg)
  inekf = cfg.filter == "inekf"
  if inekf and (cfg.smoother or cfg.sweep):
    raise ValueError("--smoother and --sweep are the report's Kalman filter's (--filter kf)")
  n_proc, writes = dist.process_count(), dist.is_writer()
  shard = None if n_proc == 1 else False  # the filters' own split is over jax.devices(): every process's, once started
  out = cfg.out or os.path.join("runs", "replay", os.path.splitext(os.path.basename(cfg.data))[0])
  err = None
  try:
    names = _names(cfg)
    _check_split(len(names), n_proc)
    if writes:
      os.makedirs(out, exist_ok=True)
  except Exception as e:
    err = e
  dist.raise_if_any(err)
  mine = dist.shard(len(names)).take(names)
  chunks = [mine[i : i + cfg.chunk] for i in range(0, len(mine), cfg.chunk)]
  n_rounds = dist.rounds(len(names), cfg.chunk)
  B = min(cfg.chunk, len(names))
  rows = [[] for _ in range(n_proc)]
  rows_s = [[] for _ in range(n_proc)]
  t_filter, steps, compile_s = 0.0, 0, None
  first, T_grid, writer, write_err = None, None, None, None
  try:
    for r in tqdm(range(n_rounds), desc="replay", unit="chunk", disable=n_rounds <= 1 or not writes):
      part, err = None, write_err  # a failed write of the last round stops every process here
      if err is None and r < len(chunks):
        try:
          part, first_c, T_grid = _replay_chunk(cfg, params, chunks[r], B, T_grid, shard, warm_up=first is None)
          first = first or first_c
          t_filter += part["t_filter"]
          steps += part["steps"]
          compile_s = compile_s if compile_s is not None else part["compile_s"]
        except Exception as e:
          err = e
      dist.raise_if_any(err)
      parts = dist.allgather_object(part) if n_proc > 1 else [part]
      for p, pa in enumerate(parts):
        if pa is not None:
          rows[p] += pa["rows"]
          rows_s[p] += pa["rows_s"]
      if writes and cfg.estimates:
        try:
          writer = writer or _estimates_writer(cfg, params, first[0], out)
          for pa in parts:
            for e in pa["estimates"] if pa is not None else ():
              writer.add(*e, pa["n_feet"])
        except Exception as e:
          write_err = e
    if writer is not None and write_err is None:
      try:
        writer.close()
      except Exception as e:
        write_err = e
    dist.raise_if_any(write_err)
  except BaseException:
    if writer is not None:
      writer.abort()
    raise
  rows = [r for rs in rows for r in rs]
  rows_s = [r for rs in rows_s for r in rs]
  steps_total = int(dist.all_sum(np.array(steps, np.int64)))
  t_filter = dist.all_max(t_filter)
  overall = M.combine(rows)
  overall["filter_steps_per_s"] = steps_total / max(t_filter, 1e-12)
  overall["filter_steps_per_s_note"] = (
    "valid steps / wall time of the jitted filter incl. "
    "measurement model and covariance output, compile excluded, "
    + (f"{n_proc} processes (the slowest one's filter time), " if n_proc > 1 else "")
    + f"{jax.local_device_count()} {jax.default_backend()} device(s){' each' if n_proc > 1 else ''}, "
    f"{os.cpu_count()} cores (shared: noisy)"
  )
  overall["compile_plus_first_run_s"] = compile_s if n_proc == 1 else dist.all_max(compile_s or 0.0)  # the slowest
  batch0 = first[0]
  result = {
    "data": cfg.data,
    "config": {k: v for k, v in dataclasses.asdict(cfg).items() if k not in dist.LAUNCH_FIELDS},
    "processes": n_proc,
    "filter": cfg.filter,
    "params": params_dict(params),
    "attitude": {
      "source": batch0.meta["orientation_source"],
      "params": {k: float(np.asarray(v)) for k, v in dataclasses.asdict(_attitude_params(cfg)).items()},
    },
    "robot": {"base_frame": batch0.meta["base_frame"], "foot_names": list(batch0.meta["foot_names"])},
    "overall": overall,
    "trajectories": rows,
  }
  if cfg.smoother:
    result["smoother"] = {"overall": M.combine(rows_s), "trajectories": rows_s}
  err = None
  if writes:  # the others wait in the collective below, so no process leaves while process 0 writes
    try:
      _write_outputs(cfg, params, result, first, names, B, T_grid, shard, out)
    except Exception as e:
      err = e
  dist.raise_if_any(err)
  return result


def _write_outputs(cfg: ReplayConfig, params, result: dict, first, names: list, B: int, T_grid: int, shard, out: str):
  """What process 0 prints and writes once every trajectory is in ``result``: the tables, the
  plots, the sweep, metrics.json (estimates.h5 is written round by round)."""
  inekf = cfg.filter == "inekf"
  rows, overall = result["trajectories"], result["overall"]
  batch0, x0, xs0, quat0 = first
  label = cfg.params or ("inekf" if inekf else cfg.preset)
  print(
    _table(rows, overall, f"filter ({label}, {cfg.dtype}, attitude {batch0.meta['orientation_source']}) on {cfg.data}")
  )
  print(
    f"filter: {overall['filter_steps_per_s'] / 1e6:.2f} M steps/s; NIS/dof {overall.get('nis_mean', float('nan')):.3f}"
    + (
      f"; NEES {overall['nees_mean']:.1f} (band {overall['nees_band95'][0]:.1f}-{overall['nees_band95'][1]:.1f})"
      if "nees_mean" in overall
      else ""
    )
  )
  if cfg.smoother:
    print(_table(result["smoother"]["trajectories"], result["smoother"]["overall"], "RTS smoother"))
  if cfg.plots:
    L = int(batch0.lengths[0]) if cfg.max_steps is None else min(int(batch0.lengths[0]), cfg.max_steps)
    t = np.asarray(batch0.t[0, :L]) - float(batch0.t[0, 0])
    _, _, Rz = M.in_truth_frame(
      x0[0, :L, :3],
      quat0[0, :L],
      batch0.true_pos[0, :L],
      batch0.true_quat[0, :L],
      bool(batch0.meta.get("truth_world_aligned", True)),
    )
    _fig1(
      os.path.join(out, "fig1.png"),
      t,
      np.asarray(batch0.true_vel[0, :L]),
      x0[0, :L, 3:6] @ Rz.T,
      None if xs0 is None else xs0[0, :L, 3:6] @ Rz.T,
      f"{batch0.names[0]}: world velocity, true vs estimated ({label})",
    )
    if batch0.has_truth:
      true_p = np.asarray(batch0.true_pos[0, :L], np.float64)
      tq = batch0.true_quat[0, :L] if "truth/base_quat" in batch0.meta.get("truth_channels", []) else None
      est_p, _, _ = M.in_truth_frame(
        x0[0, :L, :3],
        np.asarray(quat0[0, :L], np.float64),
        true_p,
        tq,
        bool(batch0.meta.get("truth_world_aligned", True)),
      )
      _path_plot(os.path.join(out, "path.png"), true_p, est_p, rows[0], f"{batch0.names[0]} ({label})")
  if cfg.sweep:
    if batch0.names != names[:B]:  # the one-process first chunk: process 0 reads the rest of it
      batch0 = with_orientation(cfg, D.load(cfg.data, names[:B], max_steps=cfg.max_steps))
    b_sw = _pad_batch(batch0, B, max(T_grid, int(np.ceil(batch0.mask.shape[1] / 1000.0) * 1000)))
    b_sw = b_sw._replace(mask=b_sw.mask.copy())
    grid = noise_sweep(params, b_sw, dtype=cfg.dtype, shard=shard)
    result["sweep"] = grid
    io.write_json(os.path.join(out, "sweep.json"), grid)
    if cfg.plots:
      _sweep_plot(
        os.path.join(out, "sweep.png"),
        grid,
        f"noise-level sweep on {len(batch0.names)} trajectories ({label})",
      )
    best = min(grid, key=lambda g: g["vel_rmse_mps"])
    print(
      "sweep (velocity RMSE m/s):",
      ", ".join(f"R x{g['r_scale']:g} Q x{g['q_scale']:g}: {g['vel_rmse_mps']:.4f}" for g in grid),
    )
    print(f"best: R x{best['r_scale']:g}, Q x{best['q_scale']:g} -> {best['vel_rmse_mps']:.4f} m/s")
  io.write_json(os.path.join(out, "metrics.json"), result)
  written = ["metrics.json"] + (["estimates.h5"] if cfg.estimates else [])
  written += (["fig1.png"] + (["path.png"] if batch0.has_truth else [])) if cfg.plots else []
  written += (["sweep.json"] + (["sweep.png"] if cfg.plots else [])) if cfg.sweep else []
  n_proc = result["processes"]
  print(f"wrote {out}/: {', '.join(written)}" + (f" (process 0 of {n_proc})" if n_proc > 1 else ""))


def main(argv: Sequence[str] | None = None) -> int:
  cfg = _parse(argv)
  try:
    replay(cfg)
  except (D.DatasetError, FileNotFoundError, ValueError, dist.DistributedError) as e:
    print(f"python -m estimator.replay: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
