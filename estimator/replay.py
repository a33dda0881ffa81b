"""Replay a dataset through the filter in batch: metrics table, metrics.json, plots.

    python -m estimator.replay DATA.h5 [--params FILE] [--out DIR] [--smoother] [--sweep]

Trajectories are read ``--chunk`` at a time (bounded memory for files larger than memory; a
progress bar when there is more than one chunk); every chunk is padded to the same (B, T grid)
so the filter compiles once. Writes ``metrics.json`` (per trajectory and overall: velocity RMSE
x/y/z/norm, drift %, height error, NEES and NIS with their 95 % chi2 bands, filter steps/s),
``fig1.png`` (the report's Fig. 1: true vs estimated vx, vy, vz and the error over time) and,
with ``--sweep``, ``sweep.png``/``sweep.json`` (the report's noise-level experiment: velocity
error against the R and Q scale).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

SWEEP_R = (0.01, 0.1, 1.0, 10.0, 100.0, 1000.0)
SWEEP_Q = (0.1, 1.0, 10.0)


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
  """Replay a biped dataset through the report's Kalman filter."""

  data: str  # HDF5 dataset (estimator.data schema)
  params: str | None = None  # JSON of filter parameters ({"base": "report"|"cheetah", ...})
  preset: str = "cheetah"  # parameters when --params is not given: report | cheetah
  out: str | None = None  # output folder (default runs/replay/<data stem>)
  chunk: int = 64  # trajectories per chunk (memory bound)
  dtype: str = "float32"  # float32 | float64
  smoother: bool = False  # also run the RTS smoother and report its error beside the filter's
  sweep: bool = False  # the report's noise-level experiment on the first chunk
  decimation: int = 1  # report §1.3.2: measurement only every N steps (1: the fix)
  decimation_mode: str = "update"  # update | filter_dt (the report's literal bug)
  plots: bool = True
  max_steps: int | None = None  # truncate trajectories (quick looks)


def _parse(argv) -> ReplayConfig:
  p = argparse.ArgumentParser(prog="python -m estimator.replay", description=__doc__.split("\n\n")[0])
  for f in dataclasses.fields(ReplayConfig):
    name = f.name if f.name == "data" else "--" + f.name.replace("_", "-")
    if f.type in ("bool", bool):
      if f.default:
        p.add_argument("--no-" + f.name, dest=f.name, action="store_false")
      else:
        p.add_argument(name, action="store_true")
    elif f.name == "data":
      p.add_argument(name)
    else:
      typ = int if f.name in ("chunk", "decimation", "max_steps") else str
      p.add_argument(name, type=typ, default=f.default)
  return ReplayConfig(**vars(p.parse_args(argv)))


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


def _load_params(cfg: ReplayConfig):
  from estimator import filter as F

  if cfg.params:
    with open(cfg.params) as fh:
      d = json.load(fh)
    d = d.get("params", d)
  else:
    d = {"base": cfg.preset}
  if cfg.decimation != 1 or cfg.decimation_mode != "update":
    d = {**d, "decimation": cfg.decimation, "decimation_mode": cfg.decimation_mode}
  return F.params_from_dict(d)


def _table(rows, overall, title):
  lines = [
    title,
    f"{'trajectory':<28}{'steps':>7}{'dist m':>8}{'vx':>8}{'vy':>8}{'vz':>8}"
    f"{'|v| m/s':>9}{'drift %':>9}{'z m':>8}{'NEES':>8}{'NIS':>7}",
  ]
  for r in rows + [dict(overall, name="overall")]:
    v = r["vel_rmse_mps"]
    lines.append(
      f"{r['name'][:27]:<28}{r['steps']:>7}{r['distance_m']:>8.2f}{v['x']:>8.4f}"
      f"{v['y']:>8.4f}{v['z']:>8.4f}{v['norm']:>9.4f}{r['drift_pct']:>9.2f}"
      f"{r['z_error_m']:>8.4f}{r.get('nees_mean', float('nan')):>8.2f}"
      f"{r.get('nis_mean', float('nan')):>7.3f}"
    )
  return "\n".join(lines)


def _fig1(path, t, true_v, est_v, smooth_v, title):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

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
  fig.savefig(path, dpi=110)
  plt.close(fig)


def noise_sweep(params, batch, r_scales=SWEEP_R, q_scales=SWEEP_Q, dtype="float32"):
  """The report's noise-level experiment: velocity RMSE (m/s) with R (all rows) and Q (the IMU
  velocity and foot blocks) scaled. Params are traced leaves: one compile for the whole grid."""
  from estimator import filter as F
  from estimator import metrics as M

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
      est = F.run_filter(p, batch, dtype=dtype)
      grid.append({"r_scale": rs, "q_scale": qs, "vel_rmse_mps": M.vel_rmse(batch, est.x)})
  return grid


def _sweep_plot(path, grid, title):
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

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
  fig.savefig(path, dpi=110)
  plt.close(fig)


def replay(cfg: ReplayConfig) -> dict:
  import jax
  from tqdm import tqdm

  from estimator import data as D
  from estimator import filter as F
  from estimator import metrics as M
  from estimator import smoother as S

  if cfg.dtype not in ("float32", "float64"):
    raise ValueError(f"--dtype {cfg.dtype!r}: expected float32 or float64")
  if cfg.dtype == "float64":
    jax.config.update("jax_enable_x64", True)
  params = _load_params(cfg)
  out = cfg.out or os.path.join("runs", "replay", os.path.splitext(os.path.basename(cfg.data))[0])
  os.makedirs(out, exist_ok=True)
  names = D.trajectory_names(cfg.data)
  chunks = [names[i : i + cfg.chunk] for i in range(0, len(names), cfg.chunk)]
  B = min(cfg.chunk, len(names))
  rows, rows_s = [], []
  t_filter, steps_total, compile_s = 0.0, 0, None
  first = None
  T_grid = None
  for names_c in tqdm(chunks, desc="replay", unit="chunk", disable=len(chunks) <= 1):
    batch = D.load(cfg.data, names_c, max_steps=cfg.max_steps)
    T = batch.mask.shape[1]
    T_grid = max(T_grid or 0, int(np.ceil(T / 1000.0) * 1000))
    padded = _pad_batch(batch, B, T_grid)
    if compile_s is None:
      t0 = time.perf_counter()
      jax.block_until_ready(F.run_filter(params, padded, dtype=cfg.dtype, return_cov=True).x)
      compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    est = F.run_filter(params, padded, dtype=cfg.dtype, return_cov=True)
    jax.block_until_ready(est.x)
    t_filter += time.perf_counter() - t0
    steps_total += int(batch.mask.sum())
    n = len(names_c)
    cut = lambda a: np.asarray(a)[:n, :T]
    x, P, nis, dof = cut(est.x), cut(est.P_axes), cut(est.nis), cut(est.nis_dof)
    rows += M.per_trajectory(batch, x, P, nis, dof)
    xs = None
    if cfg.smoother:
      _, sm = S.run_smoother(params, padded, dtype=cfg.dtype)
      xs = cut(sm.x)
      rows_s += M.per_trajectory(batch, xs, cut(sm.P_axes))
    if first is None:
      first = (batch, x, xs)
  overall = M.combine(rows)
  overall["filter_steps_per_s"] = steps_total / max(t_filter, 1e-12)
  overall["filter_steps_per_s_note"] = (
    "valid steps / wall time of the jitted filter incl. "
    "measurement model and covariance output, compile excluded, "
    f"{jax.device_count()} {jax.default_backend()} device(s), "
    f"{os.cpu_count()} cores (shared: noisy)"
  )
  overall["compile_plus_first_run_s"] = compile_s
  result = {
    "data": cfg.data,
    "config": dataclasses.asdict(cfg),
    "params": F.params_to_dict(params),
    "overall": overall,
    "trajectories": rows,
  }
  print(_table(rows, overall, f"filter ({cfg.params or cfg.preset}, {cfg.dtype}) on {cfg.data}"))
  print(
    f"filter: {overall['filter_steps_per_s'] / 1e6:.2f} M steps/s; NIS/dof {overall['nis_mean']:.3f} "
    f"(95 % band {overall['nis_band95'][0]:.3f}-{overall['nis_band95'][1]:.3f}); NEES "
    f"{overall['nees_mean']:.1f} (band {overall['nees_band95'][0]:.1f}-{overall['nees_band95'][1]:.1f})"
  )
  if cfg.smoother:
    so = M.combine(rows_s)
    result["smoother"] = {"overall": so, "trajectories": rows_s}
    print(_table(rows_s, so, "RTS smoother"))
  batch0, x0, xs0 = first
  if cfg.plots:
    L = int(batch0.lengths[0]) if cfg.max_steps is None else min(int(batch0.lengths[0]), cfg.max_steps)
    t = np.asarray(batch0.t[0, :L]) - float(batch0.t[0, 0])
    _fig1(
      os.path.join(out, "fig1.png"),
      t,
      np.asarray(batch0.true_vel[0, :L]),
      x0[0, :L, 3:6],
      None if xs0 is None else xs0[0, :L, 3:6],
      f"{batch0.names[0]}: world velocity, true vs estimated ({cfg.params or cfg.preset})",
    )
  if cfg.sweep:
    b_sw = _pad_batch(batch0, B, T_grid)
    b_sw = b_sw._replace(mask=b_sw.mask.copy())
    grid = noise_sweep(params, b_sw, dtype=cfg.dtype)
    result["sweep"] = grid
    with open(os.path.join(out, "sweep.json"), "w") as fh:
      json.dump(grid, fh, indent=1)
    if cfg.plots:
      _sweep_plot(
        os.path.join(out, "sweep.png"),
        grid,
        f"noise-level sweep on {len(batch0.names)} trajectories ({cfg.params or cfg.preset})",
      )
    best = min(grid, key=lambda g: g["vel_rmse_mps"])
    print(
      "sweep (velocity RMSE m/s):",
      ", ".join(f"R x{g['r_scale']:g} Q x{g['q_scale']:g}: {g['vel_rmse_mps']:.4f}" for g in grid),
    )
    print(f"best: R x{best['r_scale']:g}, Q x{best['q_scale']:g} -> {best['vel_rmse_mps']:.4f} m/s")
  with open(os.path.join(out, "metrics.json"), "w") as fh:
    json.dump(result, fh, indent=1)
  print(
    f"wrote {out}/metrics.json"
    + (", fig1.png" if cfg.plots else "")
    + (", sweep.png" if cfg.sweep and cfg.plots else "")
  )
  return result


def main(argv: Sequence[str] | None = None) -> int:
  cfg = _parse(argv)
  from estimator import data as D

  try:
    replay(cfg)
  except (D.DatasetError, FileNotFoundError, ValueError) as e:
    print(f"python -m estimator.replay: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
