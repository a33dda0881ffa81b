"""Writes the notebooks of this folder (outputs empty): ``python notebooks/_build.py``.

The notebooks are generated so that their code stays reviewable as Python here; edit this file,
re-run it, and commit the .ipynb files it writes. ``tests/test_notebooks.py`` executes them
(with ``QUICK=1``, which shrinks every setting) and checks that the committed files carry no outputs.
"""

import os

import nbformat
from nbformat import v4

HERE = os.path.dirname(os.path.abspath(__file__))

SETUP = """\
import os, sys, tempfile
# Run from notebooks/ or from the repository root: find the root (it holds pyproject.toml).
ROOT = os.path.abspath(os.getcwd())
while not os.path.exists(os.path.join(ROOT, "pyproject.toml")) and os.path.dirname(ROOT) != ROOT:
    ROOT = os.path.dirname(ROOT)
sys.path.insert(0, ROOT)
QUICK = os.environ.get("QUICK", "0") == "1"   # tiny settings (CI); unset for real ones
import numpy as np
import matplotlib.pyplot as plt
%matplotlib inline
print("repo:", ROOT, "| QUICK:", QUICK)"""


def nb(cells):
  book = v4.new_notebook()
  book.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
  book.metadata["language_info"] = {"name": "python"}
  book.cells = [v4.new_markdown_cell(c[3:]) if c.startswith("md:") else v4.new_code_cell(c) for c in cells]
  for i, c in enumerate(book.cells):  # stable ids: rebuilding gives the same file
    c.id = f"cell-{i:02d}"
  return book


CARTPOLE = [
  "md:# 01 — Cart-pole reinforcement learning\n\n"
  "Make an MJX cart-pole env, train PPO briefly, plot the reward curve and watch a rollout.\n"
  "Set `QUICK=1` in the environment for a ~1 minute run (CI does); the full setting is the "
  "tiny run of `tests/test_train.py`, which learns to balance level-(1) starts.",
  SETUP,
  "md:## The environment\n\nEnvs are `brax.envs.Env`s; every reward, start and rate is a config "
  "field (`mjx_envs/registry.py`).",
  """\
import jax, jax.numpy as jnp
import mjx_envs
print(mjx_envs.names())
env = mjx_envs.make("cartpole_balance", init="balance_1")
state = jax.jit(env.reset)(jax.random.PRNGKey(0))
state = jax.jit(env.step)(state, jnp.zeros(env.action_size))
print("observation", env.observation_size, "action", env.action_size, "dt", env.dt, "s")
print("obs after one step:", np.round(np.asarray(state.obs), 3), "reward", float(state.reward))""",
  "md:## Train PPO briefly\n\nOne frozen config (`train.ppo.defaults_for`) with a few fields "
  "shrunk; the run folder holds `config.json`, checkpoints, `metrics.jsonl` and `eval.json`.",
  """\
import dataclasses
from train import ppo
tiny = dict(num_timesteps=245_760, num_envs=64, batch_size=64, num_minibatches=4, unroll_length=20,
            num_updates_per_batch=4, num_evals=3, num_eval_envs=64, eval_episodes=64)
if QUICK:  # one training epoch of the same length: the same compiled programs as the tiny run
    tiny.update(num_timesteps=122_880, num_evals=2)
out = tempfile.mkdtemp(prefix="nb01-")
cfg = dataclasses.replace(ppo.defaults_for("cartpole_balance"), out=out, init="balance_1", video=False,
                          seed=0, **tiny)
res = ppo.train_ppo(cfg, quiet=True)
print("run folder:", res.run_dir)
print("final eval: mean return %.1f, success %.0f %%" % (res.eval["mean_return"], 100 * res.eval["success_rate"]))""",
  "md:## Reward curve",
  """\
%matplotlib inline
# (train.ppo saved reward_curve.png with matplotlib's Agg backend; switch back to inline)
from toolkit import io as run_io
rows = run_io.read_jsonl(os.path.join(res.run_dir, "metrics.jsonl"))
steps = [r["step"] for r in rows]
rew = np.array([r["eval_reward"] for r in rows])
std = np.array([r.get("eval_reward_std", 0.0) for r in rows])
plt.figure(figsize=(6, 3.5))
plt.plot(steps, rew, "o-")
plt.fill_between(steps, rew - std, rew + std, alpha=0.2)
plt.xlabel("env steps"); plt.ylabel("eval reward"); plt.title("PPO on cartpole_balance (balance_1 starts)")
plt.grid(alpha=0.3); plt.show()""",
  "md:## A rollout, as a video if rendering is available",
  """\
from toolkit import video
from train import evaluate, policies
algo, cfg2, env_name, over, params, step = evaluate.load_run(res.run_dir, "best")
policy = policies.make_policy(algo, cfg2, env.observation_size, env.action_size, params)
r = evaluate.evaluate_policy(env_name, over, policy, episodes=4, seconds=5.0, seed=0)
q = np.concatenate([r["_traj"]["qpos0"][0][None], r["_traj"]["qpos"][0]], axis=0)
plt.figure(figsize=(6, 3))
t = np.arange(q.shape[0]) * r["_env"].dt
plt.plot(t, q[:, 0], label="cart x (m)"); plt.plot(t, q[:, 1], label="pole angle (rad)")
plt.xlabel("t (s)"); plt.legend(); plt.grid(alpha=0.3); plt.show()
why = video.render_available()
if why is None:
    from IPython.display import Video, display
    path = video.render_qpos(r["_env"].mj_model, q, r["_env"].dt, os.path.join(res.run_dir, "nb_rollout.mp4"))
    display(Video(path, embed=True))
else:
    print("video skipped:", why)""",
]

BIPED = [
  "md:# 02 — Biped state estimation (the report's Kalman filter)\n\n"
  "Load a recorded walking dataset, run the report's IMU + leg-kinematics filter (eqs. (26)-(27), "
  "`estimator.filter.report_defaults`) under three measurement-noise settings, plot true vs "
  "estimated velocity like the report's Fig. 1, and sweep the noise levels.",
  SETUP,
  """\
from estimator import data as D, filter as F, metrics as M, replay
path = os.path.join(ROOT, "examples", "biped_small.h5")
batch = D.load(path, max_steps=2000 if QUICK else None)
print(len(batch.names), "trajectories, padded shape", batch.mask.shape, "dt", batch.meta["dt_s"], "s")""",
  'md:## Three R settings (Fig. 1)\n\nThe report: "with R gets larger, the error of the '
  "estimate gets smaller\". Its values did not survive; here R is the preset's times 0.1, 1, 10.",
  """\
base = F.report_defaults()
ests = {}
for rs in (0.1, 1.0, 10.0):
    p = base.replace(r_pos=base.r_pos * rs, r_vel=base.r_vel * rs,
                     r_height_l=base.r_height_l * rs, r_height_r=base.r_height_r * rs)
    ests[rs] = np.asarray(F.run_filter(p, batch).x)
    print(f"R x {rs:g}: velocity RMSE {M.vel_rmse(batch, ests[rs]):.4f} m/s")""",
  """\
L = int(batch.lengths[0]); t = np.asarray(batch.t[0, :L]) - float(batch.t[0, 0])
vt = np.asarray(batch.true_vel[0, :L])
fig, ax = plt.subplots(3, 4, figsize=(14, 7), sharex=True)
for r, (rs, x) in enumerate(ests.items()):
    for i, nm in enumerate("xyz"):
        ax[r, i].plot(t, vt[:, i], color="orange", label="true")
        ax[r, i].plot(t, x[0, :L, 3 + i], color="tab:blue", lw=0.8, label="estimate")
        ax[r, i].set_ylabel(f"v{nm} world (m/s)")
    ax[r, 3].plot(t, np.linalg.norm(x[0, :L, 3:6] - vt, axis=-1), color="tab:red", lw=0.8)
    ax[r, 3].set_ylabel("|v error| (m/s)"); ax[r, 0].set_title(f"R x {rs:g}", loc="left")
ax[0, 0].legend(); [a.set_xlabel("t (s)") for a in ax[-1]]
fig.suptitle(batch.names[0] + ": true vs estimated world velocity"); fig.tight_layout(); plt.show()""",
  "md:## Noise sweep\n\n`estimator.replay.noise_sweep` scales R (all rows) and Q (velocity and "
  "foot blocks); the parameters are traced leaves, so the grid compiles once.",
  """\
r_scales = (0.1, 1.0, 10.0) if QUICK else replay.SWEEP_R
q_scales = (1.0,) if QUICK else replay.SWEEP_Q
grid = replay.noise_sweep(base, batch, r_scales=r_scales, q_scales=q_scales)
plt.figure(figsize=(6, 3.5))
for qs in q_scales:
    pts = sorted((g["r_scale"], g["vel_rmse_mps"]) for g in grid if g["q_scale"] == qs)
    plt.plot(*zip(*pts), "o-", label=f"Q x {qs:g}")
plt.xscale("log"); plt.xlabel("R scale"); plt.ylabel("velocity RMSE (m/s)"); plt.legend(); plt.grid(alpha=0.3)
plt.show()
best = min(grid, key=lambda g: g["vel_rmse_mps"])
print("best: R x %g, Q x %g -> %.4f m/s" % (best["r_scale"], best["q_scale"], best["vel_rmse_mps"]))""",
  "md:More: `python -m estimator.replay examples/biped_small.h5 --sweep --smoother` (metrics "
  "table, NEES/NIS, RTS smoother), `python -m estimator.tune` (gradient-tuned noise).",
]

PILCO = [
  "md:# 03 — Model-based double swing-up (report §2.7.1, PILCO-style)\n\n"
  "Fit the report's MLP dynamics model (hidden 128 and 64) of the double cart-pole on random "
  "MJX-labelled transitions, measure its one-step and open-loop prediction error, and run a "
  "short collect → fit → improve loop. With `QUICK=1` every setting is tiny (the swing-up will "
  "not succeed); `python -m train.pilco` runs the real one, whose controller is a "
  "swing-up trajectory optimised through the model and tracked by a time-varying LQR "
  "(`models/trajopt.py`; 98 % of 100 hanging starts held on seed 0, see README). The cells "
  "below show the model and the balance hand-over.",
  SETUP,
  """\
import dataclasses, jax, jax.numpy as jnp
import mjx_envs
from models import dynamics as dyn
from train import pilco
env = mjx_envs.make("double_cartpole_swingup", init="swingup_noise")
n = 4096 if QUICK else 50_000
cfg = dataclasses.replace(pilco.defaults_for("double_cartpole_swingup"), random_samples=n,
                          model_iterations=100 if QUICK else 2000, model_batch=256 if QUICK else 1024)
s, a, s2 = pilco.random_transitions(cfg, env, jax.random.PRNGKey(0), n)
n_hold = n // 10
held = (s[:n_hold], a[:n_hold], s2[:n_hold])
dcfg = cfg.dynamics_config()
model, losses = dyn.fit(dcfg, jax.random.PRNGKey(1), s[n_hold:], a[n_hold:], s2[n_hold:])
plt.figure(figsize=(5, 3)); plt.semilogy(np.asarray(losses)); plt.xlabel("iteration")
plt.ylabel("normalised MSE"); plt.title("dynamics fit"); plt.grid(alpha=0.3); plt.show()""",
  "md:## Prediction error\n\nOne step on held-out random transitions (relative to the spread "
  "of the true deltas), and open loop: the model gets only the start and the actions.",
  """\
names = ["x", "θ1", "θ2", "ẋ", "θ̇1", "θ̇2"]
rmse = dyn.one_step_rmse(dcfg, model, *held)
rel = rmse / np.asarray(held[2] - held[0]).std(0)
print("one-step RMSE / delta std:", dict(zip(names, np.round(rel, 3))))
# open loop from hanging starts, random actions, 2 s
B, T = 16, 40
s0 = pilco.hanging_starts(jax.random.PRNGKey(2), B, 0.1)
acts = jax.random.uniform(jax.random.PRNGKey(3), (B, T, 1), jnp.float32, -0.3, 0.3)
step = jax.jit(jax.vmap(pilco.mjx_step_fn(env)))
truth, x = [], s0
for k in range(T):
    x = step(x, acts[:, k]); truth.append(x)
truth = jnp.stack(truth, 1)
err = dyn.open_loop_errors(dcfg, model, s0, acts, truth)
t = (np.arange(T) + 1) * env.dt
plt.figure(figsize=(6, 3.5))
for i, nm in enumerate(names):
    plt.semilogy(t, err[:, i], label=nm)
plt.xlabel("prediction horizon (s)"); plt.ylabel("RMSE"); plt.legend(fontsize=7); plt.grid(alpha=0.3)
plt.title("open-loop model error"); plt.show()""",
  "md:## The controller on the real system\n\nThe controller is a swing-up part with an LQR "
  "hand-over at upright; here the LQR is designed on the *learned* model (linearised at "
  "upright). Without `QUICK`, a short collect → fit → improve loop (`pilco.run_loop` with the "
  "trajectory-optimisation controller, one real trial per iteration) builds the "
  "swing-up first; with `QUICK` the nominal is hanging rest, not optimised (the search's "
  "compile alone exceeds CI's budget), so only the balance half is shown. Two starts: hanging, "
  "and 0.05 rad off upright.",
  """\
if QUICK:
    lp = pilco.Loop(cfg, env)
    lp.set_lqr(model, "learned")
    T = lp.traj_steps  # a nominal that stays hanging: TVLQR along it, the LQR near upright
    params = lp.tracking(model, jnp.tile(pilco.hanging_rest(), (T + 1, 1)), jnp.zeros((T, 1)))
    lcfg = cfg
else:
    lcfg = dataclasses.replace(cfg, random_samples=50_000, iterations=3)  # hand-over: MJX LQR (default)
    params = pilco.run_loop(lcfg, env, jax.random.PRNGKey(0), log=print)["params"]
geom = pilco.Geometry(env)
s0 = jnp.stack([pilco.hanging_starts(jax.random.PRNGKey(4), 1, 0.1)[0],
                jnp.array([0.0, 0.05, -0.05, 0.0, 0.0, 0.0])])
S, A = pilco.rollout_real(env, lcfg, params, s0, int((2.0 if QUICK else 10.0) / env.dt))
S = np.asarray(S); t = np.arange(S.shape[1]) * env.dt
plt.figure(figsize=(6, 3))
for b, lab in enumerate(["hanging start", "near-upright start"]):
    plt.plot(t, geom.l1 * np.cos(S[b, :, 1]) + geom.l2 * np.cos(S[b, :, 1] + S[b, :, 2]), label=lab)
plt.axhline(0.95 * geom.max_tip_m, color="k", ls=":", label="95 % of the tip's height")
plt.xlabel("t (s)"); plt.ylabel("tip height (m)"); plt.title("controller on the real (MJX) system")
plt.legend(fontsize=7); plt.grid(alpha=0.3); plt.show()
S = S[0]""",
  """\
from toolkit import video
why = video.render_available()
if why is None:
    from IPython.display import Video, display
    path = video.render_qpos(env.mj_model, S[:, :3], env.dt, os.path.join(tempfile.mkdtemp(), "swing.mp4"))
    display(Video(path, embed=True))
else:
    print("video skipped:", why)""",
]


def main():
  for name, cells in (
    ("01_cartpole_rl.ipynb", CARTPOLE),
    ("02_biped_ekf.ipynb", BIPED),
    ("03_pilco_double_pendulum.ipynb", PILCO),
  ):
    book = nb(cells)
    nbformat.validate(book)
    path = os.path.join(HERE, name)
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
      nbformat.write(book, fh)
    os.replace(tmp, path)
    print("wrote", path)


if __name__ == "__main__":
  main()
