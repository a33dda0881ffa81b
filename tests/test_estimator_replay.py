"""The replay and tuning entry points on the committed example dataset and the Go1 log."""

import json
import os
import re

import h5py
import numpy as np
import pytest

from estimator import data, replay, tune
from estimator import filter as F
from estimator import inekf as IE
from estimator.importers import column_map

DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples", "biped_small.h5")
needs_data = pytest.mark.skipif(not os.path.exists(DATA), reason="examples/biped_small.h5 absent")


@needs_data
def test_replay_writes_metrics_and_figures(tmp_path):
  rc = replay.main(
    [
      DATA,
      "--out",
      str(tmp_path),
      "--chunk",
      "3",
      "--max-steps",
      "1500",
      "--sweep",
      "--smoother",
      "--rpe-delta-m",
      "0.25",
    ]
  )
  assert rc == 0
  m = json.load(open(tmp_path / "metrics.json"))
  o = m["overall"]
  assert o["trajectories"] == 4 and o["steps"] == 4 * 1500
  for k in ("x", "y", "z", "norm"):
    assert 0 < o["vel_rmse_mps"][k] < 0.5
  for k in ("drift_pct", "z_error_m", "nees_mean", "nis_mean", "filter_steps_per_s"):
    assert o[k] > 0
  lo, hi = o["nis_band95"]
  assert lo < 1 < hi
  assert len(m["sweep"]) == len(replay.SWEEP_R) * len(replay.SWEEP_Q)
  assert "smoother" in m
  for f in ("fig1.png", "path.png", "sweep.png", "sweep.json", "estimates.h5"):
    assert (tmp_path / f).stat().st_size > 0
  assert not [p for p in os.listdir(tmp_path) if p.startswith(".tmp")]
  for k in ("ate_m", "ate_origin_m", "rpe_pct", "yaw_drift_deg"):
    assert np.isfinite(o[k]), k


@needs_data
def test_replay_writes_the_estimates_the_filter_computes(tmp_path):
  assert replay.main([DATA, "--out", str(tmp_path), "--max-steps", "1200", "--no-plots", "--preset", "report"]) == 0
  b = data.load(DATA, max_steps=1200)
  est = F.run_filter(F.report_defaults(), b, return_cov=True)
  with h5py.File(tmp_path / "estimates.h5") as f:
    assert sorted(f["trajectories"]) == b.names and f.attrs["orientation_source"] == "stream"
    g = f["trajectories"][b.names[1]]
    np.testing.assert_allclose(g["base_vel"][()], np.asarray(est.x)[1, :, 3:6], atol=1e-5)
    np.testing.assert_allclose(g["foot_pos"][()], np.asarray(est.x)[1, :, 6:].reshape(-1, 2, 3), atol=1e-5)
    P = np.asarray(est.P_axes)[1]  # (T, 3, 4, 4): axis c, state (p, v, foot_L, foot_R)
    np.testing.assert_allclose(g["var/base_pos"][()], P[:, :, 0, 0], rtol=1e-5)
    np.testing.assert_allclose(g["var/foot_pos"][()][:, 1, 2], P[:, 2, 3, 3], rtol=1e-5)
    np.testing.assert_allclose(g["base_quat"][()], b.imu_quat[1], atol=1e-7)
    np.testing.assert_allclose(g["time"][()], b.t[1])


@needs_data
def test_replay_runs_the_invariant_ekf_and_writes_what_it_computes(tmp_path):
  assert replay.main([DATA, "--filter", "inekf", "--out", str(tmp_path), "--max-steps", "1200", "--no-plots"]) == 0
  m = json.load(open(tmp_path / "metrics.json"))
  assert m["filter"] == "inekf" and m["params"]["filter"] == "inekf"
  o = m["overall"]
  assert o["nees_dof"] == 9 and np.isfinite(o["nees_mean"]) and 0 < o["ate_m"] < 0.5
  b = data.load(DATA, max_steps=1200)
  est = IE.run_filter(IE.default_params(), b, return_cov=True)
  with h5py.File(tmp_path / "estimates.h5") as f:
    assert f.attrs["orientation_source"] == "inekf (initial: the orientation stream)"
    g = f["trajectories"][b.names[1]]
    np.testing.assert_allclose(g["base_vel"][()], np.asarray(est.x)[1, :, 3:6], atol=1e-5)
    np.testing.assert_allclose(g["base_quat"][()], np.asarray(est.quat)[1], atol=1e-6)
    np.testing.assert_allclose(g["var/base_pos"][()], np.asarray(est.var)[1, :, 6:9], rtol=1e-5)
    np.testing.assert_allclose(g["var/foot_pos"][()][:, 1], np.asarray(est.var)[1, :, 12:15], rtol=1e-5)


@needs_data
def test_replay_refuses_parameters_of_the_other_filter(tmp_path, capsys):
  kf_params = tmp_path / "kf.json"
  kf_params.write_text(json.dumps({"base": "report", "r_vel": 0.2}))
  assert replay.main([DATA, "--filter", "inekf", "--params", str(kf_params), "--out", str(tmp_path)]) == 2
  assert "unknown InEKF parameter(s) ['r_vel']" in capsys.readouterr().err
  ie_params = tmp_path / "ie.json"
  ie_params.write_text(json.dumps(IE.params_to_dict(IE.default_params())))
  assert replay.main([DATA, "--params", str(ie_params), "--out", str(tmp_path)]) == 2
  assert "add --filter inekf" in capsys.readouterr().err
  assert replay.main([DATA, "--filter", "ukf", "--out", str(tmp_path)]) == 2
  assert "expected kf or inekf" in capsys.readouterr().err
  assert replay.main([DATA, "--filter", "inekf", "--smoother", "--out", str(tmp_path)]) == 2


def test_every_replay_option_says_what_it_does_and_its_default():
  text = replay.build_parser().format_help()
  opts = re.findall(r"^  (--[a-z-]+)", text, flags=re.M)
  assert len(opts) == len(dataclasses_fields()) - 1  # every field but the positional data
  for chunk in re.split(r"\n  (?=--)", text.split("options:")[1])[1:]:
    assert "[default:" in chunk and len(chunk.split("[default:")[0].split()) > 3, chunk


def dataclasses_fields():
  import dataclasses

  return dataclasses.fields(replay.ReplayConfig)


def test_replay_names_a_missing_file(tmp_path, capsys):
  assert replay.main([str(tmp_path / "nope.h5"), "--out", str(tmp_path)]) == 2
  assert "nope.h5" in capsys.readouterr().err


@needs_data
def test_tuning_lowers_the_training_loss_and_writes_loadable_params(tmp_path):
  res = tune.tune(tune.TuneConfig(data=DATA, steps=4, max_steps=800, out=str(tmp_path)))
  h = res["loss_history"]
  assert h[-1] < h[0]
  p = json.load(open(tmp_path / "tuned_params.json"))
  cfg = replay.ReplayConfig(data=DATA, params=str(tmp_path / "tuned_params.json"))
  params = replay.load_params(cfg)
  assert abs(float(params.r_vel) - p["r_vel"]) < 1e-6 * max(1.0, p["r_vel"])


@needs_data
def test_tuning_the_invariant_ekf_lowers_its_loss_and_replays(tmp_path):
  res = tune.tune(tune.TuneConfig(data=DATA, filter="inekf", steps=2, lr=0.3, max_steps=400, out=str(tmp_path)))
  h = res["loss_history"]
  assert h[-1] < h[0] and set(res["comparison"]) >= {"inekf", "inekf+roll", "tuned", "report"}
  p = json.load(open(tmp_path / "tuned_params.json"))
  assert p["filter"] == "inekf" and p["kin_var"] != IE.default_params().kin_var
  params = replay.load_params(
    replay.ReplayConfig(data=DATA, filter="inekf", params=str(tmp_path / "tuned_params.json"))
  )
  assert abs(float(params.gyro_var) - p["gyro_var"]) < 1e-6 * p["gyro_var"]


GO1 = os.environ.get("GO1_DATA", os.path.join(os.path.dirname(__file__), "..", "..", "shared", "realdata", "go1"))
GO1_MAP = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples", "go1_columns.toml")


@pytest.mark.skipif(not os.path.exists(os.path.join(GO1, "go1.csv")), reason=f"Go1 log absent at {GO1}")
def test_replay_on_the_imported_go1_log(tmp_path):
  h5 = column_map.import_log(GO1_MAP, str(tmp_path / "go1.h5"), data_dir=GO1)
  out = tmp_path / "run"
  assert replay.main([h5, "--out", str(out), "--max-steps", "4000", "--preset", "report"]) == 0
  o = json.load(open(out / "metrics.json"))["overall"]
  for k in ("drift_pct", "ate_m", "yaw_drift_deg"):
    assert np.isfinite(o[k]), k
  assert 0 < o["ate_m"] < 1.0 and o["distance_m"] > 3.0
  with h5py.File(out / "estimates.h5") as f:
    g = f["trajectories"]["go1_trot"]
    assert g["foot_pos"].shape == (4000, 4, 3) and g["var/foot_pos"].shape == (4000, 4, 3)
    assert list(
      json.loads(f.attrs["foot_names"]) if isinstance(f.attrs["foot_names"], str) else f.attrs["foot_names"]
    ) == ["FR_foot", "FL_foot", "RR_foot", "RL_foot"]
    assert f.attrs["orientation_source"] == "mahony"
  assert (out / "path.png").stat().st_size > 0
  assert replay.main([h5, "--out", str(out), "--attitude", "stream"]) == 2  # no stream in this log
  ie = tmp_path / "inekf"
  assert replay.main([h5, "--filter", "inekf", "--out", str(ie), "--max-steps", "4000", "--no-plots"]) == 0
  m = json.load(open(ie / "metrics.json"))
  assert 0 < m["overall"]["ate_m"] < 1.0 and np.isfinite(m["overall"]["yaw_drift_deg"])
  assert "nees_mean" not in m["overall"]  # mocap truth in its own world: no NEES
  with h5py.File(ie / "estimates.h5") as f:
    assert f.attrs["orientation_source"] == "inekf (initial: accelerometer tilt, yaw 0)"
