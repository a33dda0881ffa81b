"""The replay and tuning entry points on the committed example dataset."""

import json
import os

import pytest

from estimator import replay, tune

DATA = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples", "biped_small.h5")
needs_data = pytest.mark.skipif(not os.path.exists(DATA), reason="examples/biped_small.h5 absent")


@needs_data
def test_replay_writes_metrics_and_figures(tmp_path):
  rc = replay.main([DATA, "--out", str(tmp_path), "--chunk", "3", "--max-steps", "1500", "--sweep", "--smoother"])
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
  for f in ("fig1.png", "sweep.png", "sweep.json"):
    assert (tmp_path / f).stat().st_size > 0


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
  params = replay._load_params(cfg)
  assert abs(float(params.r_vel) - p["r_vel"]) < 1e-6 * max(1.0, p["r_vel"])
