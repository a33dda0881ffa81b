"""Closed-loop episodes of an exported policy in plain MuJoCo: no JAX between observation and force.

The run's exported policy (``policy.npz``, :func:`train.export.numpy_policy`; or an ONNX session)
acts on the env's observation (:meth:`mjx_envs.cartpole.CartPole.observation`, NumPy), and native
MuJoCo steps the same MJCF the env simulates (:func:`mjx_envs.cartpole.load_mj_model`: the same
trims, float64). What a :class:`~mjx_envs.cartpole.Perturbation` changes is applied by the env's own
helpers (``perturbed_mj_model``, ``applied_action``, ``push_force``), so both backends run one
definition of each plant.

:func:`episodes` returns the trajectory dict of :func:`train.rollout.episodes_fn` (same keys, shapes
and freezing after an episode's end), so :func:`train.evaluate.score` scores both backends alike.
Rewards and end rules are computed after the episodes, from the recorded states, by the env's
``transition`` (the only JAX here, outside the control loop).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import mujoco
import numpy as np

from mjx_envs.cartpole import MAX_SPEED
from train import export

# id(env) -> jitted vmapped transition (reward, done) over flat states
_TRANSITIONS: dict[int, tuple[Any, Any]] = {}


def check_exported(exported: dict[str, Any], env, where: str = "policy export") -> None:
  """ValueError naming both sizes when the export's observation size is not the env's."""
  n_obs = int(np.asarray(exported["obs_mean"]).shape[-1])
  if n_obs != env.observation_size:
    raise ValueError(
      f"{where}: observation size {n_obs} does not match env {env.config.model!r} as configured "
      f"(observation size {env.observation_size}); export the run's own policy (python -m train.export RUN_DIR)"
    )
  if int(exported["action_size"]) != env.action_size:
    raise ValueError(f"{where}: action size {int(exported['action_size'])}, env's {env.action_size}")


def policy_fn(exported: dict[str, Any], onnx_path: str | None = None) -> Callable[[np.ndarray], np.ndarray]:
  """``act(obs (B, obs_size)) -> (B, act)``: the NumPy forward pass, or onnxruntime on ``onnx_path``."""
  if onnx_path is None:
    return export.numpy_policy(exported)
  import onnxruntime as ort

  sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
  return lambda obs: sess.run(["action"], {"obs": np.asarray(obs, np.float32)})[0].astype(np.float64)


def _transition(env):
  if id(env) not in _TRANSITIONS:
    _TRANSITIONS[id(env)] = (env, jax.jit(jax.vmap(env.transition)))
  return _TRANSITIONS[id(env)][1]


def episodes(
  env,
  act: Callable[[np.ndarray], np.ndarray],
  qpos0: np.ndarray,
  qvel0: np.ndarray,
  n_steps: int,
  *,
  action_repeat: int = 1,
  perturbation=None,
  seed: int = 0,
) -> dict[str, np.ndarray]:
  """``B`` episodes of ``n_steps`` control steps from ``qpos0, qvel0 (B, nq)``.

  ``perturbation``: one plant per episode (a NumPy :class:`~mjx_envs.cartpole.Perturbation` with
  leading axis B; the env must be ``perturbable``); None: the env's nominal plant. Sensor noise is
  drawn by NumPy from ``seed``. ``action_repeat``: decide every that many steps, hold between.
  """
  c = env.config
  qpos0, qvel0 = np.asarray(qpos0, np.float64), np.asarray(qvel0, np.float64)
  B, nq = qpos0.shape
  T = int(n_steps)
  if perturbation is None and env.perturbable:
    nominal = jax.tree.map(np.asarray, env.nominal_perturbation())
    perturbation = jax.tree.map(lambda v: np.broadcast_to(v, (B, *np.shape(v))), nominal)
  plants = [jax.tree.map(lambda v, b=b: v[b], perturbation) for b in range(B)] if perturbation is not None else None
  if plants is None:
    base = env.mj_model
    models = [base] * B
  else:
    models = [env.perturbed_mj_model(p) for p in plants]
  datas = [mujoco.MjData(m) for m in models]
  for b, (m, d) in enumerate(zip(models, datas)):
    d.qpos[:], d.qvel[:] = qpos0[b], qvel0[b]
    mujoco.mj_forward(m, d)
  K = c.max_latency_steps
  queue = np.zeros((B, K, env.action_size))
  latency = np.array([int(p.latency_steps) for p in plants]) if plants is not None else np.zeros(B, int)
  std = np.zeros((B, 2 * nq))
  if c.obs_noise_std is not None:
    scale = np.array([float(p.obs_noise_scale) for p in plants]) if plants is not None else np.ones(B)
    std = np.asarray(c.obs_noise_std, np.float64)[None] * scale[:, None]
  rng = np.random.default_rng(seed)
  mid, half = (env.ctrl_range[0] + env.ctrl_range[1]) / 2, (env.ctrl_range[1] - env.ctrl_range[0]) / 2

  last_obs = None  # the previous step's observation, whose readings the next one carries (observed_states)

  def observe(q, v):
    nonlocal last_obs
    e = std * rng.standard_normal((B, 2 * nq))
    q, v = q + e[:, :nq], v + e[:, nq:]
    hist = [None if last_obs is None else env.history_after(last_obs[b]) for b in range(B)]
    last_obs = np.stack([env.observation(q[b], v[b], queue[b], hist[b]) for b in range(B)])
    return last_obs

  qpos, qvel = np.empty((B, T, nq)), np.empty((B, T, nq))
  actions, ctrls, times = np.empty((B, T, env.action_size)), np.empty((B, T, env.action_size)), np.empty((B, T))
  nan = np.zeros((B, T), bool)
  q, v = qpos0.copy(), qvel0.copy()
  held = np.zeros((B, env.action_size))
  pushed = [plants is not None and float(p.push_force_n) != 0.0 for p in (plants or [None] * B)]
  for t in range(T):
    if t % action_repeat == 0:
      held = np.clip(np.asarray(act(observe(q, v)), np.float64).reshape(B, env.action_size), -1.0, 1.0)
    elif c.observed_states:
      observe(q, v)  # the env reads its sensors every control step, held action or not
    a = held
    motor = a
    if K:
      hist = np.concatenate([a[:, None], queue], axis=1)
      motor, queue = hist[np.arange(B), latency], hist[:, :K]
    for b, (m, d) in enumerate(zip(models, datas)):
      if t and nan[b, t - 1]:
        nan[b, t] = True
        continue
      d.ctrl[:] = mid + half * motor[b]
      for _ in range(c.n_substeps):
        if pushed[b]:
          d.xfrc_applied[env.push_body, 0] = env.push_force(plants[b], np.float64(d.time))
        mujoco.mj_step(m, d)
      if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.abs(d.qvel) < MAX_SPEED)):
        nan[b, t] = True  # as MJX: the last good state is kept and the episode ends
        d.qpos[:], d.qvel[:] = q[b], v[b]
      q[b], v[b] = d.qpos, d.qvel
    qpos[:, t], qvel[:, t], times[:, t] = q, v, [d.time for d in datas]
    actions[:, t], ctrls[:, t] = a, motor
  flat = lambda x: np.asarray(x, np.float32).reshape(B * T, *x.shape[2:])
  reward, done = _transition(env)(flat(qpos), flat(qvel), flat(ctrls), flat(times))
  reward = np.asarray(reward, np.float64).reshape(B, T)
  done = np.maximum(np.asarray(done, np.float64).reshape(B, T), nan)
  reward = np.where(nan, 0.0, reward)
  return _freeze(qpos0, qpos, qvel, actions, reward, done)


def _freeze(qpos0, qpos, qvel, actions, reward, done) -> dict[str, np.ndarray]:
  """Episodes frozen at their first end, as :func:`train.rollout.episodes_fn` records them."""
  B, T = done.shape
  ended = done > 0
  first = np.where(ended.any(axis=1), np.argmax(ended, axis=1), T)
  t = np.arange(T)[None]
  alive = (t <= first[:, None]).astype(np.float32)
  idx = np.minimum(t, first[:, None])
  take = lambda x: np.take_along_axis(x, idx.reshape(B, T, *([1] * (x.ndim - 2))), axis=1)
  return dict(
    qpos=take(qpos),
    qvel=take(qvel),
    action=actions,
    reward=reward * alive,
    done=done * alive,
    alive=alive,
    qpos0=qpos0,
  )
