"""Model-based swing-up: the dynamics model, gradients through it, the loop, the run folder."""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_envs
from models import dynamics as dyn
from models import trajopt as to
from train import pilco, run_config
from train.pilco import controller as pilco_controller
from train.pilco import loop as pilco_loop


def test_model_fits_a_known_linear_system():
  # s' = A s + B a, a stable linear system (oracle); the model predicts the
  # delta, so it must learn (A - I) s + B a to a small fraction of its spread.
  rng = np.random.default_rng(0)
  A = np.eye(3) + 0.05 * rng.standard_normal((3, 3))
  B = rng.standard_normal((3, 1))
  s = rng.uniform(-1, 1, (6000, 3)).astype(np.float32)
  a = rng.uniform(-1, 1, (6000, 1)).astype(np.float32)
  s2 = (s @ A.T + a @ B.T).astype(np.float32)
  cfg = dyn.DynamicsConfig(hidden=(32, 32), iterations=1500, batch_size=256, ensemble_size=2)
  params, losses = dyn.fit(cfg, jax.random.PRNGKey(0), s[:5000], a[:5000], s2[:5000])
  assert float(losses[-1]) < 0.05 * float(losses[0])
  rmse = dyn.one_step_rmse(cfg, params, s[5000:], a[5000:], s2[5000:])
  spread = (s2 - s)[5000:].std(0)
  assert np.all(rmse < 0.05 * spread), (rmse, spread)
  # every member learnt it, not only the mean
  per = np.asarray(dyn.predict_all(cfg, params, jnp.asarray(s[5000:]), jnp.asarray(a[5000:])))
  assert per.shape == (2, 1000, 3)
  assert np.all(np.sqrt(((per - s2[5000:]) ** 2).mean(1)) < 0.08 * spread)


def test_features_are_periodic_in_angle_dims():
  s = jnp.array([0.3, 1.0, -2.0])
  f1 = dyn.features(s, jnp.zeros(1), (1, 2))
  f2 = dyn.features(s + jnp.array([0.0, 2 * np.pi, -2 * np.pi]), jnp.zeros(1), (1, 2))
  np.testing.assert_allclose(f1, f2, atol=1e-5)
  assert f1.shape == (3 - 2 + 4 + 1,)


def test_fit_is_deterministic_and_weights_select_data():
  s = jnp.linspace(-1, 1, 200)[:, None]
  a = jnp.zeros((200, 1))
  cfg = dyn.DynamicsConfig(hidden=(8,), iterations=300, batch_size=32)
  # targets differ on the two halves; weight only the first half
  s2 = jnp.where(s < 0, s + 0.5, s - 0.5)
  w = jnp.where(s[:, 0] < 0, 1.0, 0.0)
  p1, l1 = dyn.fit(cfg, jax.random.PRNGKey(3), s, a, s2, weights=w)
  _p2, l2 = dyn.fit(cfg, jax.random.PRNGKey(3), s, a, s2, weights=w)
  np.testing.assert_array_equal(l1, l2)
  left = dyn.one_step_rmse(cfg, p1, s[:100], a[:100], s2[:100])
  right = dyn.one_step_rmse(cfg, p1, s[100:], a[100:], s2[100:])
  assert left[0] < 0.5 * right[0]


def test_dynamics_config_errors_name_the_field():
  for kw, field in [
    (dict(hidden=()), "hidden"),
    (dict(learning_rate=0.0), "learning_rate"),
    (dict(ensemble_size=0), "ensemble_size"),
    (dict(angle_dims=(1, 1)), "angle_dims"),
  ]:
    with pytest.raises(ValueError, match=field):
      dyn.DynamicsConfig(**kw).validate()
  with pytest.raises(ValueError, match="weights"):
    dyn.fit(
      dyn.DynamicsConfig(hidden=(4,), iterations=1),
      jax.random.PRNGKey(0),
      jnp.zeros((3, 1)),
      jnp.zeros((3, 1)),
      jnp.zeros((3, 1)),
      weights=jnp.zeros(3),
    )


@pytest.fixture(scope="module")
def env():
  # as train_pilco builds it (same env config), so the run-folder test reuses the loops' programs
  return mjx_envs.make("double_cartpole_swingup", init="swingup_noise")


def test_obs_from_state_is_the_envs_observation(env):
  geom = pilco.Geometry(env)
  for q, v in [([0.1, 2.5, -3.0], [0.2, 1.0, -2.0]), ([-0.4, -3.3, 7.0], [1.0, -5.0, 3.0])]:
    st = jax.jit(env.reset_to)(jnp.array(q), jnp.array(v))
    s = jnp.concatenate([st.data.qpos, st.data.qvel])
    np.testing.assert_allclose(pilco.obs_from_state(geom, s), st.obs, atol=1e-5)
    e = pilco.state_from_obs(st.obs)
    np.testing.assert_allclose(jnp.sin(e[1:3]), jnp.sin(s[1:3]), atol=1e-5)


def test_lqr_on_a_known_system():
  # double integrator, dt = 0.1: the closed loop must be stable and K match
  # the Riccati fixed point (P = Q + A'PA - A'PB(R+B'PB)^-1 B'PA).
  A = np.array([[1.0, 0.1], [0.0, 1.0]])
  B = np.array([[0.005], [0.1]])
  K, P = pilco.lqr(A, B, (1.0, 1.0), 1.0)
  assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1)
  resid = 1.0 * np.eye(2) + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(1.0 + B.T @ P @ B, B.T @ P @ A) - P
  assert np.abs(resid).max() < 1e-3 * np.abs(P).max()


def test_gradient_through_model_trajectory_cost_matches_finite_differences(env):
  # the trajectory optimisation's objective: d cost / d actions through a model rollout
  cfg = pilco.PILCOConfig(model_hidden=(16,), ensemble_size=2)
  model = dyn.init(cfg.dynamics_config(), jax.random.PRNGKey(1), 6, 1)
  T = 10
  stage, final = pilco.traj_costs(cfg, T, jnp.eye(6))
  f = pilco.model_step(cfg, model)
  U = 0.3 * jnp.sin(jnp.arange(T, dtype=jnp.float32))[:, None]
  s0 = pilco.hanging_rest() + jnp.array([0.0, 0.05, -0.03, 0.0, 0.0, 0.0])
  loss = lambda U: to.trajectory_cost(f, stage, final, s0, U)
  g = jax.grad(loss)(U)
  v = jax.random.normal(jax.random.PRNGKey(4), U.shape)
  v = v / jnp.linalg.norm(v)
  eps = 1e-2
  fd = (loss(U + eps * v) - loss(U - eps * v)) / (2 * eps)
  an = jnp.sum(g * v)
  assert abs(float(an)) > 1e-4
  np.testing.assert_allclose(float(an), float(fd), rtol=2e-2)


TINY = dict(
  random_samples=4000,
  model_iterations=300,
  model_refit_iterations=50,
  iterations=1,
  trial_seconds=0.5,
  model_hidden=(32,),
  ensemble_size=2,
  traj_seconds=0.5,
  traj_restarts=2,
  traj_iterations=30,
  traj_reopt_iterations=10,
  track_tail_steps=2,
  # the loops and the run folder track the same library controller, so they share its programs
  track_library=True,
  eval_episodes=3,
  hold_seconds=1.0,
  # the hold test's episodes are hold_seconds + 10 s long: evaluating as long shares their program
  eval_seconds=11.0,
  upper_bound=False,
  video=False,
)


@pytest.fixture(scope="module")
def loops(env):
  """The trajopt loop run once per scripted scenario (trial outcomes fixed), shared by the loop tests.

  The scenarios differ only in loop-only fields (:attr:`PILCOConfig.LOOP_ONLY`), so the first run
  builds the loop's programs and the others reuse them (``built``: programs each run added).
  """
  mp = pytest.MonkeyPatch()
  calls, made, script = [], [], {"ups": iter(())}
  orig_search, orig_tracking = pilco.Loop.traj_search, pilco.Loop.tracking

  def counting(self, *a, **k):
    calls.append(1)
    return orig_search(self, *a, **k)

  def recording(self, *a, **k):
    made.append(orig_tracking(self, *a, **k))
    return made[-1]

  mp.setattr(pilco.Loop, "traj_search", counting)
  mp.setattr(pilco.Loop, "tracking", recording)
  mp.setattr(pilco_loop, "upright_at_end", lambda geom, S, dt, seconds=1.0: np.array([next(script["ups"])]))

  def run(ups, **over):
    calls.clear()
    made.clear()
    script["ups"] = iter(ups)
    cfg = pilco.PILCOConfig(**{**TINY, "stop_after_successes": 3, **over})
    n = len(pilco_controller.PROGRAMS)
    out = pilco.run_loop(cfg, env, jax.random.PRNGKey(0))
    built.append(len(pilco_controller.PROGRAMS) - n)
    return cfg, out, len(calls), list(made)

  built = []
  try:
    return {
      # trial 0 fails (re-optimised after the refit), then one controller holds three starts: stop
      "streak": run([False, True, True, True], iterations=6),
      # up, up, down (one controller), then a new controller fails: the budget ends before a streak of 3
      "budget": run([True, True, False, False], iterations=4),
      # without the freeze it re-optimises after every trial, successful ones too
      "no_freeze": run([True, True], iterations=2, stop_after_successes=2, freeze_on_success=False),
      "built": built,
    }
  finally:
    mp.undo()


def test_short_trajopt_loop_lowers_the_model_cost(env, loops):
  cfg, out, _, _ = loops["streak"]
  h, lp = out["history"], out["loop"]
  assert len(h) == 4 and h[-1]["interaction_s"] == pytest.approx(4 * cfg.trial_seconds)
  T = int(round(cfg.traj_seconds / env.dt))
  # the optimised swing-up beats doing nothing on the model it was optimised on
  idle = lp.traj_cost(out["model"], jnp.zeros((T, 1)))
  assert h[1]["model_cost_after"] < 0.9 * idle, (h, idle)
  # re-optimising after the refit never ends above the warm start (the last nominal)
  assert h[1]["model_cost_after"] <= h[1]["model_cost_before"] + 1e-4 * abs(h[1]["model_cost_before"])
  p = out["params"]
  # the main nominal + 8 library nominals + the 2-step upright tail
  n = 9 * T + 2
  assert p["S"].shape == (n + 1, 6) and p["U"].shape == (n, 1) and p["Kt"].shape == (n, 1, 6)
  np.testing.assert_allclose(p["S"][-2:], 0.0)  # the tail rests upright
  np.testing.assert_allclose(p["Kt"][-1], p["K"])
  # the tracking controller is an observation policy: on the nominal's own start it applies U[0] - 0
  geom = pilco.Geometry(env)
  for i in (0, 8 * T):  # first library nominal's start, the main nominal's start (hanging rest)
    a = pilco.act(cfg, p, pilco.obs_from_state(geom, p["S"][i]))
    np.testing.assert_allclose(a, jnp.clip(p["U"][i], -1, 1), atol=1e-4)
  np.testing.assert_allclose(p["S"][8 * T], pilco.hanging_rest(), atol=1e-6)
  # without the library (the default) it tracks the main nominal alone: its T steps + the tail
  one = pilco.Loop(dataclasses.replace(cfg, track_library=False), env)
  one.lqr_K, one.lqr_P = lp.lqr_K, lp.lqr_P
  q = one.tracking(out["model"], p["S"][8 * T : 9 * T + 1], p["U"][8 * T : 9 * T], key=jax.random.PRNGKey(0))
  assert q["S"].shape == (T + 3, 6) and q["U"].shape == (T + 2, 1) and q["Kt"].shape == (T + 2, 1, 6)
  np.testing.assert_allclose(q["S"][: T + 1], p["S"][8 * T : 9 * T + 1])
  np.testing.assert_allclose(q["Kt"][-1], p["K"])


def test_freeze_on_success_keeps_the_controller_and_stops_on_its_streak(env, loops):
  # after the first upright trial the same controller is re-tested on new starts and never
  # re-optimised; three upright trials in a row stop the loop
  cfg, out, n_searches, _ = loops["streak"]
  assert len(out["history"]) == 4 and n_searches == 2
  assert [r["trial_upright_at_end"] for r in out["history"]] == [False, True, True, True]
  starts = [t[0][0] for t in out["trials"]]
  # random starts until a trial ends upright, then the re-tests from the start square's corners
  assert cfg.verify_starts == "box"
  box = np.asarray(pilco.verification_starts(cfg.start_noise_rad))
  np.testing.assert_allclose(starts[2], box[0], atol=1e-6)
  np.testing.assert_allclose(starts[3], box[1], atol=1e-6)
  assert not any(np.allclose(starts[i], b) for i in (0, 1) for b in box)
  geom = pilco.Geometry(env)
  for S, A in out["trials"][1:]:  # ... one controller: each trial's first action is its action
    np.testing.assert_allclose(
      A[0], pilco.act(cfg, out["params"], pilco.obs_from_state(geom, S[0]), jnp.int32(0)), atol=1e-5
    )
  # the controller counts its steps (windowed lookup); train.evaluate's rollout carries the
  # count and replays a trial's actions exactly
  from train import evaluate as ev

  pol = pilco.make_policy(cfg, 11, 1, out["params"])
  assert cfg.track_window >= 0 and hasattr(pol, "step") and int(pol.init_carry) == 0
  S, A = out["trials"][-1]
  r = ev._rollout_fn(env, pol, A.shape[0])(S[None, 0, :3], S[None, 0, 3:], jax.random.split(jax.random.PRNGKey(1), 1))
  np.testing.assert_allclose(np.asarray(r["action"][0]), A, atol=1e-5)
  # time-free (the old lookup) is the same controller without the count
  free = pilco.make_policy(dataclasses.replace(cfg, track_window=-1), 11, 1, out["params"])
  assert not hasattr(free, "step")
  # without the freeze it re-optimises after every trial (two upright trials show it)
  _, out, n_searches, _ = loops["no_freeze"]
  assert len(out["history"]) == 2 and n_searches == 2


def test_budget_end_returns_the_controller_of_the_longest_streak(loops):
  # trials: up, up, down (same controller), then a new controller fails; no streak of 3
  # completes, so the loop hands over the first controller, not the last one tried
  _, out, _, made = loops["budget"]
  assert len(out["history"]) == 4 and len(made) == 2
  assert out["params"] is made[0]


def test_equal_runs_share_their_compiled_programs(loops):
  # the scenarios differ in the stop rule, the freeze and the iteration count (loop-only fields):
  # the second and third run build no program (so trace and compile nothing of the loop's)
  first, *later = loops["built"]
  assert first > 0 and later == [0, 0], loops["built"]


def test_run_folder_and_train_evaluate(tmp_path):
  from train import evaluate as ev

  cfg = pilco.PILCOConfig(out=str(tmp_path), **TINY)
  res = pilco.train_pilco(cfg, quiet=True)
  e = res.eval
  for k in (
    "success_rate",
    "episodes",
    "mean_return",
    "median_time_to_upright_s",
    "action_jitter",
    "hold_test",
    "interaction_s",
    "model_quality",
  ):
    assert k in e
  assert e["interaction_s"] == pytest.approx(0.5)
  for h in ("10_steps", "50_steps", "100_steps"):
    assert set(e["model_quality"]["open_loop"]["controller"][h]) == {
      "x",
      "theta1",
      "theta2",
      "x_dot",
      "theta1_dot",
      "theta2_dot",
    }
  # a run folder saved before the policy search was removed names its fields: they are dropped on load
  path = os.path.join(res.run_dir, "config.json")
  with open(path) as f:
    saved = json.load(f)
  saved["config"].update(RETIRED_FIELDS)
  with open(path, "w") as f:
    json.dump(saved, f)
  # same checkpoint, same starts (seed) -> same scores as the run's own evaluation
  e2 = ev.evaluate_run(res.run_dir, episodes=3, seconds=11.0, seed=10_000, videos=False, out_name="eval2.json")
  assert e2["algo"] == "pilco"
  assert e2["mean_return"] == pytest.approx(e["mean_return"], rel=1e-5)


# the MLP policy search's fields as an older run folder's config.json holds them (their defaults)
RETIRED_FIELDS = dict(
  controller="trajopt",
  swing_max_action=0.3,
  policy_hidden=[64, 64],
  horizon_s=3.0,
  policy_batch=96,
  policy_steps=300,
  policy_first_steps=1500,
  policy_lr=1e-3,
  grad_clip=1.0,
  upper_bound_steps=1500,
)


def test_retired_fields_are_dropped_on_load_and_a_policy_checkpoint_is_refused_by_name():
  cfg = pilco.PILCOConfig(**TINY)
  saved = {**json.loads(json.dumps(dataclasses.asdict(cfg))), **RETIRED_FIELDS}
  assert set(RETIRED_FIELDS) <= set(pilco.PILCOConfig.RETIRED)
  assert run_config.from_saved(pilco.PILCOConfig, saved) == cfg
  with pytest.raises(ValueError, match="policy_hiden"):  # a misspelt key is still an error
    run_config.from_saved(pilco.PILCOConfig, {**saved, "policy_hiden": [8]})
  # a controller='policy' checkpoint: its "swing" MLP has no controller left to run it
  old = {"swing": {"params": {}}, "K": np.zeros((1, 6)), "P": np.eye(6)}
  with pytest.raises(ValueError, match=r"swing.*policy search"):
    pilco.make_policy(cfg, 11, 1, old)


def test_program_config_blanks_only_what_no_program_reads():
  fields = {f.name for f in dataclasses.fields(pilco.PILCOConfig)}
  assert set(pilco.PILCOConfig.LOOP_ONLY) <= fields
  a = pilco.PILCOConfig(**TINY)
  b = dataclasses.replace(a, seed=3, iterations=7, stop_after_successes=2, track_library=True, out="elsewhere")
  assert a.program_config() == b.program_config()
  assert all(getattr(a.program_config(), k) is None for k in pilco.PILCOConfig.LOOP_ONLY)
  # a field a program reads stays in the key
  assert dataclasses.replace(a, lqr_switch=5.0).program_config() != a.program_config()


def test_config_errors_name_the_field():
  for kw, field in [
    (dict(env="cartpole_swingup"), "env"),
    (dict(cost="nope"), "cost"),
    (dict(trial_weight=1.0), "trial_weight"),
    (dict(lqr_q=(1.0,)), "lqr_q"),
    (dict(traj_lr=-1.0), "traj_lr"),
    (dict(eval_init="nope"), "init"),
    (dict(rail_soft_m=1.5), "rail_soft_m"),
    (dict(track_scale=(1.0,)), "track_scale"),
    (dict(traj_max_action=2.0), "traj_max_action"),
    (dict(traj_restarts=0), "traj_restarts"),
    (dict(track_window=-2), "track_window"),
    (dict(verify_starts="corners"), "verify_starts"),
  ]:
    with pytest.raises(ValueError, match=field):
      pilco.PILCOConfig(**kw).validate()


def test_cli_parses_float_tuples_and_widths():
  from train import common

  cfg = common.parse_cli(
    pilco.PILCOConfig,
    pilco.defaults_for,
    ["--lqr-q", "10,10,10,0.1,0.1,0.1", "--model-hidden", "32x16", "--track-scale", "0.5,0.2,0.2,1,2,3"],
    prog="t",
    description="",
  )
  assert cfg.lqr_q == (10.0, 10.0, 10.0, 0.1, 0.1, 0.1)
  assert cfg.model_hidden == (32, 16)
  assert cfg.track_scale == (0.5, 0.2, 0.2, 1.0, 2.0, 3.0)
  with pytest.raises(SystemExit):
    common.parse_cli(pilco.PILCOConfig, pilco.defaults_for, ["--lqr-q", "1,a"], prog="t", description="")
