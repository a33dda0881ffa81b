"""train.reproduce: the estimator experiments on tiny settings, the markdown, and failure rows.

The full ``--quick`` run trains several policies (minutes on 2 cores), so CI tests the driver on the
experiments that need no training; the training experiments are the same driver around train.*
entry points that have their own tests.
"""

import json
import os

import pytest

from train import reproduce as rp

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def quick_subset(tmp_path_factory):
  out = tmp_path_factory.mktemp("repro")
  cfg = rp.ReproduceConfig(
    quick=True,
    out=str(out / "plots"),
    md=str(out / "REPRODUCTION.md"),
    runs_dir=str(out / "runs"),
    only="ekf_noise,decimation,dh_tables,boom",
  )

  def boom(ctx):
    raise RuntimeError("component missing")

  rp.EXPERIMENTS["boom"] = ("An experiment whose component is missing", boom)
  try:
    rows = rp.reproduce(cfg)
  finally:
    del rp.EXPERIMENTS["boom"]
  return cfg, rows


def test_each_experiment_gives_ours_report_and_plot(quick_subset):
  cfg, rows = quick_subset
  by = {r["name"]: r for r in rows}
  for name in ("ekf_noise", "decimation", "dh_tables"):
    r = by[name]
    assert r["status"] == "ok", r["status"]
    assert r["ours"] and r["report"]
    assert os.path.getsize(r["plot"]) > 1000 and r["plot"].startswith(cfg.out)
  ekf = [x["vel_rmse_mps"] for x in by["ekf_noise"]["details"]["rows"]]
  assert [x["r_scale"] for x in by["ekf_noise"]["details"]["rows"]] == [0.1, 1.0, 10.0]
  assert all(0 < e < 1.0 for e in ekf), ekf  # m/s: a working filter on a 0.5 m/s walk
  dec = [x["vel_rmse_mps"] for x in by["decimation"]["details"]["rows"]]
  assert len(set(dec)) == 3, dec  # the bug changes the estimate
  us = by["dh_tables"]["details"]["us_per_config"]
  assert us["model_batched"] < us["model"]


def test_failing_experiment_is_a_not_run_row(quick_subset):
  cfg, rows = quick_subset
  r = next(r for r in rows if r["name"] == "boom")
  assert r["status"] == "not run: RuntimeError: component missing"
  md = open(cfg.md).read()
  assert "not run: RuntimeError: component missing" in md


def test_markdown_and_results_json(quick_subset):
  cfg, rows = quick_subset
  md = open(cfg.md).read()
  assert "**These are `--quick` numbers**" in md
  for r in rows:
    assert r["title"] in md
  for r in rows:
    if r["plot"]:
      rel = os.path.relpath(r["plot"], os.path.dirname(cfg.md))
      assert f"]({rel})" in md
  res = json.load(open(os.path.join(cfg.out, "results.json")))
  assert [r["name"] for r in res["rows"]] == [r["name"] for r in rows]
  assert not [n for n in os.listdir(cfg.out) if ".tmp" in n]


def test_same_seed_same_numbers(quick_subset, tmp_path):
  _, rows = quick_subset
  cfg = rp.ReproduceConfig(
    quick=True,
    out=str(tmp_path),
    md=str(tmp_path / "R.md"),
    runs_dir=str(tmp_path / "runs"),
    only="ekf_noise,decimation",
  )
  again = rp.reproduce(cfg)
  first = {r["name"]: r["details"]["rows"] for r in rows if r["name"] in ("ekf_noise", "decimation")}
  for r in again:
    assert r["details"]["rows"] == first[r["name"]]


def test_unknown_experiment_is_an_error_listing_the_names(tmp_path):
  assert rp.main(["--only", "nope", "--out", str(tmp_path), "--md", str(tmp_path / "R.md")]) == 2


def test_only_keeps_the_other_rows_of_the_same_settings(tmp_path):
  """Re-running one experiment with --only keeps the rest of the table; another seed does not."""

  def cfg(only, seed=0):
    return rp.ReproduceConfig(
      quick=True, out=str(tmp_path), md=str(tmp_path / "R.md"), runs_dir=str(tmp_path / "runs"), only=only, seed=seed
    )

  first = {r["name"]: r for r in rp.reproduce(cfg("dh_tables,decimation"))}
  rows = rp.reproduce(cfg("dh_tables"))
  assert [r["name"] for r in rows] == ["decimation", "dh_tables"]  # the EXPERIMENTS order
  dec = rows[0]
  assert dec["kept"] and dec["details"] == first["decimation"]["details"]
  assert not rows[1].get("kept")
  res = json.load(open(tmp_path / "results.json"))
  assert [r["name"] for r in res["rows"]] == ["decimation", "dh_tables"]
  md = open(tmp_path / "R.md").read()
  assert "re-ran only `--only dh_tables`): decimation." in md
  assert first["decimation"]["title"] in md
  other = rp.reproduce(cfg("dh_tables", seed=1))
  assert [r["name"] for r in other] == ["dh_tables"]
