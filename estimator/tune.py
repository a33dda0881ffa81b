"""Gradient-based tuning of the filter's noise parameters (beyond the report).

    python -m estimator.tune DATA.h5 [--filter kf|inekf] [--steps 60] [--test-fraction 0.25] [--out DIR]

``--filter inekf`` tunes the invariant EKF's (:mod:`estimator.inekf`) gyro, accelerometer,
contact, encoder and kinematic noise the same way, through its scan; ``--inekf-params FILE`` starts
from a parameter file (e.g. a grid's result) and ``--inekf-fields`` names the float fields tuned
(any of :data:`estimator.inekf.FLOAT_FIELDS`, each positive, stepped as its log). A step whose loss
or gradient is not finite ends the InEKF's descent at the last finite parameters (``stopped`` in
``tune.json``).

The loss is the mean squared velocity error against the ground truth over the valid steps of
the *training* trajectories; ``jax.grad`` goes through the measurement model and the whole
``lax.scan`` (``jax.checkpoint`` per step keeps memory to the carry), Adam (optax) steps the
log-variances. The held-out trajectories then compare the tuned values with the report's
hand-set ones and MIT Cheetah's defaults. Writes ``tuned_params.json`` (loadable by
``estimator.replay --params``) and ``tune.json``.

Several processes (``--coordinator-address``, ``--num-processes``, ``--process-id``, their
``JAX_*`` variables, or a SLURM step: :mod:`toolkit.distributed`): the split is drawn from the
trajectory names alone, each process reads only its contiguous shard of the training and of the
held-out trajectories, and each step's loss and gradient are the sums over processes of every
shard's squared errors divided by the valid steps of *all* training trajectories (the all-process
mean, weighted by steps: the one-process gradient), so every process takes the same Adam step;
process 0 writes the files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence

import numpy as np

from estimator import data as D
from estimator import filter as F
from estimator import inekf as IE
from estimator import metrics as M
from toolkit import distributed as dist
from toolkit import io

# log-parameterised leaves (tied pairs share one value): positive by construction
TUNED = {
  "q_pos": ("q_pos",),
  "q_vel": ("q_vel",),
  "q_foot": ("q_foot_l", "q_foot_r"),
  "r_pos": ("r_pos",),
  "r_vel": ("r_vel",),
  "r_height": ("r_height_l", "r_height_r"),
  "swing_scale": ("swing_scale",),
}
TUNED_INEKF = ("gyro_var", "acc_var", "contact_var", "encoder_var", "kin_var")


@dataclasses.dataclass(frozen=True)
class TuneConfig(dist.LaunchConfig):
  """Tune the filter's noise variances by gradient descent on a training split."""

  data: str  # HDF5 dataset with ground truth
  filter: str = "kf"  # kf (the report's Kalman filter) | inekf (the invariant EKF)
  init: str = "cheetah"  # starting preset (kf): report | cheetah; the InEKF starts from its defaults
  inekf_params: str | None = None  # inekf: JSON parameter file to start from (its roll_radius_m wins)
  inekf_fields: str = "gyro_var,acc_var,contact_var,encoder_var,kin_var"  # inekf: comma-separated fields tuned
  roll_radius_m: float = 0.03  # rolling-foot correction used while tuning (0: the report's point foot)
  steps: int = 60  # Adam steps
  lr: float = 0.1  # Adam learning rate on log-variances
  test_fraction: float = 0.25  # held-out share of the trajectories (at least one)
  max_steps: int | None = 4000  # truncate trajectories for the gradient (memory, time)
  seed: int = 0  # split seed
  out: str | None = None  # output folder (default runs/tune/<data stem>)


def _split(n: int, frac: float, seed: int):
  idx = np.random.default_rng(seed).permutation(n)
  n_test = max(1, int(round(frac * n)))
  if n - n_test < 1:
    raise ValueError(f"{n} trajectories: need at least 2 to split into train and test")
  return np.sort(idx[n_test:]), np.sort(idx[:n_test])


def _sub(batch, idx, max_steps=None):
  T = batch.mask.shape[1] if max_steps is None else min(batch.mask.shape[1], max_steps)
  out = {}
  for k, v in batch._asdict().items():
    if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == batch.mask.shape[0]:
      v = v[idx]
      if v.ndim >= 2 and v.shape[1] == batch.mask.shape[1]:
        v = v[:, :T]
      out[k] = v
  out["names"] = [batch.names[i] for i in idx]
  out["lengths"] = np.minimum(np.asarray(batch.lengths)[idx], T)
  return batch._replace(**out)


def make_loss(base, batch, remat=True, robot=None):
  """loss(log_theta, arrays, n_valid=None) = sum |v_est - v_true|^2 over the valid steps / n_valid
  (default: the batch's valid steps, the mean); pure and jittable. Returns (value_and_grad of it,
  jitted; theta0; params_of; arrays). ``robot``: default the batch's
  (:func:`estimator.filter.batch_robot`: its robot file, or the biped)."""
  import jax
  import jax.numpy as jnp

  arrays = F.sensor_arrays(batch)
  true_v = jnp.asarray(batch.true_vel, jnp.float32)
  mask = jnp.asarray(batch.mask)
  dt = F.batch_dt(batch)
  robot = robot or F.batch_robot(batch)

  class _B:
    pass

  def params_of(theta):
    kw = {}
    for k, leaves in TUNED.items():
      for leaf in leaves:
        kw[leaf] = jnp.exp(theta[k])
    return base.replace(**kw)

  def loss(theta, arrays, n_valid=None):
    b = _B()
    for k, v in arrays.items():
      setattr(b, k, v)
    b.meta = {"dt_s": dt}
    p = params_of(theta)
    est = F.filter_inputs(p, F.make_inputs(p, b, robot=robot), remat=remat)
    e = jnp.sum((est.x[..., 3:6] - true_v) ** 2, -1)
    return jnp.sum(jnp.where(mask, e, 0.0)) / (jnp.sum(mask) if n_valid is None else n_valid)

  theta0 = {k: jnp.log(jnp.asarray(getattr(base, leaves[0]), jnp.float32)) for k, leaves in TUNED.items()}
  return jax.jit(jax.value_and_grad(loss)), theta0, params_of, arrays


def make_inekf_loss(base, batch, remat=True, robot=None, fields=TUNED_INEKF):
  """:func:`make_loss` for the InEKF: loss(log_theta, arrays, n_valid=None) = sum |v_est - v_true|^2
  over the valid steps / n_valid (the filter's world is the truth's: the orientation stream's first
  sample sets its yaw). ``fields``: the float fields of :class:`estimator.inekf.InEKFParams`
  tuned (as their logs; each must be positive in ``base``)."""
  import jax
  import jax.numpy as jnp

  arrays = F.sensor_arrays(batch)
  true_v = jnp.asarray(batch.true_vel, jnp.float32)
  mask = jnp.asarray(batch.mask)
  dt = F.batch_dt(batch)
  robot = robot or F.batch_robot(batch)
  q0 = IE.first_quat(batch, jnp.float32)

  def params_of(theta):
    return base.replace(**{k: jnp.exp(theta[k]) for k in fields})

  def loss(theta, arrays, n_valid=None):
    p = params_of(theta)
    b = F.SensorBatch(**arrays, meta={"dt_s": dt})
    est = IE.filter_batch(p, IE.make_inputs(p, b, jnp.float32, robot), quat0=q0, return_cov=False, remat=remat)
    e = jnp.sum((est.x[..., 3:6] - true_v) ** 2, -1)
    return jnp.sum(jnp.where(mask, e, 0.0)) / (jnp.sum(mask) if n_valid is None else n_valid)

  bad = [k for k in fields if k not in IE.FLOAT_FIELDS or not float(getattr(base, k)) > 0]
  if bad:
    raise ValueError(
      f"--inekf-fields {bad}: each must be a positive float field of the InEKF's parameters {list(IE.FLOAT_FIELDS)}"
    )
  theta0 = {k: jnp.log(jnp.asarray(getattr(base, k), jnp.float32)) for k in fields}
  return jax.jit(jax.value_and_grad(loss)), theta0, params_of, arrays


def _check_split(n_train: int, n_proc: int) -> None:
  if n_train < n_proc:
    raise ValueError(
      f"{n_train} training trajectories cannot be split over {n_proc} processes (each needs at least one): "
      f"run with at most {n_train} processes, or lower --test-fraction"
    )


def _rows(p, b, shard):
  """Metrics rows of parameters ``p`` on this process's batch ``b`` (none for an empty shard)."""
  if b is None:
    return []
  is_ie = isinstance(p, IE.InEKFParams)
  est = (IE if is_ie else F).run_filter(p, b, shard=shard)
  quat = np.asarray(est.quat) if is_ie else None
  return M.per_trajectory(b, np.asarray(est.x), None, np.asarray(est.nis), np.asarray(est.nis_dof), quat=quat)


def tune(cfg: TuneConfig) -> dict:
  settings = dist.resolve(cfg)
  if settings is not None and settings.num_processes:  # refused before any process waits for the others
    _check_split(len(_split(len(D.trajectory_names(cfg.data)), cfg.test_fraction, cfg.seed)[0]), settings.num_processes)
  dist.initialize(settings)  # before any other JAX call
  import jax
  import optax

  if cfg.filter not in ("kf", "inekf"):
    raise ValueError(f"--filter {cfg.filter!r}: expected kf or inekf")
  n_proc, writes = dist.process_count(), dist.is_writer()
  shard = None if n_proc == 1 else False  # the filters' own split is over jax.devices(): every process's, once started
  err = None
  try:
    names = D.trajectory_names(cfg.data)
    tr, te = _split(len(names), cfg.test_fraction, cfg.seed)
    _check_split(len(tr), n_proc)
    my_tr, my_te = dist.shard(len(tr)).take(list(tr)), dist.shard(len(te)).take(list(te))
    mine = sorted({*my_tr, *my_te})  # one process: every trajectory, as one load
    batch = D.load(cfg.data, [names[i] for i in mine])
    if not batch.has_truth:
      raise ValueError(f"{cfg.data}: no ground truth; tuning needs truth/base_vel")
    at = {i: k for k, i in enumerate(mine)}
    train = _sub(batch, [at[i] for i in my_tr], cfg.max_steps)
    test = _sub(batch, [at[i] for i in my_te]) if my_te else None
  except Exception as e:
    err = e
  dist.raise_if_any(err)
  inekf = cfg.filter == "inekf"
  if inekf:
    if cfg.inekf_params:
      with open(cfg.inekf_params) as fh:
        d = json.load(fh)
      base = IE.params_from_dict(d.get("params", d))
    else:
      base = IE.default_params(roll_radius_m=cfg.roll_radius_m)
    fields = tuple(f.strip() for f in cfg.inekf_fields.split(",") if f.strip())
    vg, theta, params_of, arrays = make_inekf_loss(base, train, fields=fields)
  else:
    base = F.PRESETS[cfg.init](roll_radius_m=cfg.roll_radius_m)
    vg, theta, params_of, arrays = make_loss(base, train)
  # every process's training steps (one process: the batch's own count, in the jitted loss)
  n_valid = None if n_proc == 1 else np.float32(dist.all_sum(np.asarray(train.mask, np.int64).sum()))
  opt = optax.adam(cfg.lr)
  state = opt.init(theta)
  history = []
  stopped = None
  prev = theta
  for i in range(cfg.steps):
    if n_proc == 1:
      loss, g = vg(theta, arrays, n_valid)
    else:  # each shard's sum over the global step count: summed, the one-process loss and gradient
      parts = dist.gather_checked(lambda th=theta: jax.tree_util.tree_map(np.asarray, vg(th, arrays, n_valid)))
      loss, g = dist.sum_in_order(parts)
    if inekf and not all(np.all(np.isfinite(np.asarray(a))) for a in [loss, *jax.tree_util.tree_leaves(g)]):
      stopped = f"step {i}: loss or gradient not finite; the parameters before it are kept"
      if writes:
        print(stopped)
      theta = prev
      break
    prev = theta
    upd, state = opt.update(g, state)
    theta = optax.apply_updates(theta, upd)
    history.append(float(loss))
    if writes and (i % 10 == 0 or i == cfg.steps - 1):
      print(f"step {i:3d}  train velocity RMSE {np.sqrt(float(loss)):.4f} m/s")
  tuned = params_of(theta)
  tuned = jax.tree_util.tree_map(lambda a: np.float32(a), tuned)
  if inekf and writes:
    print("tuned: " + ", ".join(f"{k} {float(getattr(tuned, k)):.4g}" for k in fields))
  candidates = {
    "report": F.report_defaults(),
    "report+roll": F.report_defaults(roll_radius_m=0.03),
    "cheetah": F.cheetah_defaults(),
    "cheetah+roll": F.cheetah_defaults(roll_radius_m=0.03),
  }
  if inekf:
    if not train.meta.get("has_orientation", True):  # the KF needs an orientation stream (replay fills one)
      candidates = {}
    candidates.update({"inekf": IE.default_params(), "inekf+roll": IE.default_params(roll_radius_m=0.03)})
    if cfg.inekf_params:
      candidates["inekf start"] = base
  candidates["tuned"] = tuned
  rows = {}
  for name, p in candidates.items():
    r = {}
    for split, b in (("train", train), ("test", test)):
      rows_all = [row for part in dist.gather_checked(lambda p=p, b=b: _rows(p, b, shard)) for row in part]
      o = M.combine(rows_all)
      r[split] = {
        "vel_rmse_mps": o["vel_rmse_mps"],
        "drift_pct": o["drift_pct"],
        "z_error_m": o["z_error_m"],
        "nis_mean": o["nis_mean"],
      }
    rows[name] = r
  pd = IE.params_to_dict(tuned) if inekf else F.params_to_dict(tuned)
  result = {
    "config": {k: v for k, v in dataclasses.asdict(cfg).items() if k not in dist.LAUNCH_FIELDS},
    "processes": n_proc,
    "train": [names[i] for i in tr],
    "test": [names[i] for i in te],
    "loss_history": history,
    "stopped": stopped,
    "tuned": pd,
    "comparison": rows,
  }
  err = None
  if writes:  # the others wait in the collective below, so no process leaves while process 0 writes
    try:
      _write_outputs(cfg, result)
    except Exception as e:
      err = e
  dist.raise_if_any(err)
  return result


def _write_outputs(cfg: TuneConfig, result: dict) -> None:
  """What process 0 prints and writes: the comparison table, tuned_params.json, tune.json."""
  print(f"{'params':<14}{'train |v| m/s':>15}{'test |v| m/s':>14}{'test drift %':>14}{'test NIS/dof':>14}")
  for name, r in result["comparison"].items():
    print(
      f"{name:<14}{r['train']['vel_rmse_mps']['norm']:>15.4f}{r['test']['vel_rmse_mps']['norm']:>14.4f}"
      f"{r['test']['drift_pct']:>14.2f}{r['test']['nis_mean']:>14.3f}"
    )
  out = cfg.out or os.path.join("runs", "tune", os.path.splitext(os.path.basename(cfg.data))[0])
  os.makedirs(out, exist_ok=True)
  pd = result["tuned"]
  io.write_json(os.path.join(out, "tuned_params.json"), pd if cfg.filter == "inekf" else {"base": cfg.init, **pd})
  io.write_json(os.path.join(out, "tune.json"), result)
  n_proc = result["processes"]
  print(f"wrote {out}/tuned_params.json, tune.json" + (f" (process 0 of {n_proc})" if n_proc > 1 else ""))


def main(argv: Sequence[str] | None = None) -> int:
  p = argparse.ArgumentParser(prog="python -m estimator.tune", description=__doc__.split("\n\n")[0])
  for f in sorted(dataclasses.fields(TuneConfig), key=lambda f: f.name in dist.LAUNCH_FIELDS):  # launch last
    if f.name == "data":
      p.add_argument("data")
      continue
    typ = {
      "steps": int,
      "seed": int,
      "max_steps": int,
      "lr": float,
      "test_fraction": float,
      "roll_radius_m": float,
      "num_processes": int,
      "process_id": int,
      "coordinator_timeout_s": int,
    }.get(f.name, str)
    h = f.metadata.get("help")
    h = h and f"{h} [default: {f.metadata.get('shown') or f.default}]"
    p.add_argument("--" + f.name.replace("_", "-"), type=typ, default=f.default, help=h)
  cfg = TuneConfig(**vars(p.parse_args(argv)))

  try:
    tune(cfg)
  except (D.DatasetError, FileNotFoundError, ValueError, dist.DistributedError) as e:
    print(f"python -m estimator.tune: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
