"""Closed-loop episodes of a policy and the upright / hold scorers every algorithm's evaluation uses.

One rollout (:func:`episodes_fn`: jit(vmap) of episodes from given starts, frozen after their
end, longer episodes as consecutive calls of one compiled chunk) and one definition of "upright"
(:func:`upright`: single pole |θ| < 0.2 rad, double pole tip height > 0.95 × its maximum), of the
final upright streak and of touching the rail, shared by :mod:`train.evaluate`, the hold tests of
:mod:`train.throw_catch`, :mod:`train.pilco` and :mod:`train.cem_swingup`.

A policy is ``policy(obs, key) -> (action, extras)``; one with state across control steps
(a controller that counts its steps, an action held for several steps) also has
``policy.init_carry`` (the state at an episode's start) and ``policy.step(obs, key, carry) ->
(action, extras, carry)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_envs import geometry

UPRIGHT_RAD = 0.2
DOUBLE_TIP_FRACTION = 0.95
RAIL_MARGIN_M = 0.01


def policy_step(policy, obs, key, carry):
  """One action of ``policy``: ``(action, extras, carry)`` (the carry passes through a policy without state)."""
  if hasattr(policy, "step"):
    return policy.step(obs, key, carry)
  a, extras = policy(obs, key)
  return a, extras, carry


def initial_carry(policy):
  """``policy.init_carry`` for a policy with state, else a dummy 0."""
  return getattr(policy, "init_carry", jnp.int32(0))


# (id(env), the policy step's jaxpr, chunk_steps, perturbed) -> (env, _Program); the env is kept so its id stays
# its own.
_PROGRAMS: dict[Any, tuple[Any, Any]] = {}


def hoisted_step(policy, obs_size: int):
  """``(step_fn, consts, carry0)``: the policy's step with every array it closes over hoisted into ``consts``.

  ``step_fn(consts, obs, key, carry) -> (action, carry)`` is one pure function per policy *structure*
  (network shapes, controller layout), whatever the weights: a jitted rollout that takes ``consts``
  as an argument compiles once for every policy of that structure, and the persistent compile cache
  serves it across runs and processes. With the weights closed over instead, each policy's rollout
  is a new XLA program (its weights are constants in it), compiled again for every checkpoint.

  Written here rather than with ``jax.closure_convert``, which hoists only values under
  differentiation and leaves concrete weights closed over.
  """
  carry0 = initial_carry(policy)

  def step(obs, key, carry):
    a, _, c = policy_step(policy, obs, key, carry)
    return a, c

  obs = jax.ShapeDtypeStruct((obs_size,), jnp.float32)
  key = jax.ShapeDtypeStruct((2,), jnp.uint32)
  closed = jax.make_jaxpr(step, return_shape=False)(obs, key, carry0)
  # Host copies: weights that live on a device (a trainer's) and weights restored from a checkpoint
  # would otherwise enter the program with different placements and compile it twice.
  consts = tuple(np.asarray(c) for c in closed.consts)
  in_tree = jax.tree.structure((obs, key, carry0))
  out_tree = jax.tree.structure(jax.eval_shape(step, obs, key, carry0))
  jaxpr = closed.jaxpr

  def step_fn(consts, obs, key, carry):
    flat = jax.tree.leaves((obs, key, carry))
    out = jax.core.eval_jaxpr(jaxpr, list(consts), *flat)
    return jax.tree.unflatten(out_tree, out)

  # Equal text = the same computation on the hoisted arrays (their shapes are in the text).
  step_fn.structure_key = (str(jaxpr), str(in_tree), str(out_tree))
  return step_fn, consts, carry0


def episodes_fn(env, policy, n_steps: int, perturbed: bool = False, chunk_steps: int | None = None):
  """jit(vmap) of episodes of ``n_steps`` control steps: ``fn(qpos0 (B, nq), qvel0 (B, nv), keys (B,))``.

  ``perturbed`` (an env whose state carries a :class:`mjx_envs.cartpole.Perturbation`):
  ``fn(qpos0, qvel0, keys, perturbation)`` with one plant per episode (leading axis B), traced, so
  one program serves every plant (the perturbation table's rows).

  ``chunk_steps`` (default ``n_steps``): the compiled program's length. Longer episodes run as
  consecutive calls of that one program, each continuing from the states where the last one
  stopped, and are cut to ``n_steps``; so tests of different lengths (the report's 10 s and 30 s)
  share one program, and the first ``chunk_steps`` steps of an episode are the same computation
  whatever its length.

  Returns a dict of arrays ``(B, n_steps, ...)`` after each control step (``qpos``, ``qvel``,
  ``action``, ``reward``, ``done``, ``alive``) and ``qpos0 (B, nq)``. Actions are clipped to
  [-1, 1]; an episode that terminates is frozen there (``alive`` goes to 0, rewards stop).

  The compiled program is shared by every policy of the same structure on this env and chunk
  length (:func:`hoisted_step`): evaluating another checkpoint, or another run of the same config,
  does not compile again.
  """
  n_steps = int(n_steps)
  chunk = n_steps if chunk_steps is None else int(chunk_steps)
  if n_steps < 1 or chunk < 1:
    raise ValueError(f"n_steps={n_steps}, chunk_steps={chunk}: expected integers >= 1")
  step_fn, consts, carry0 = hoisted_step(policy, env.observation_size)
  ck = (id(env), step_fn.structure_key, chunk, bool(perturbed))
  if ck not in _PROGRAMS:
    _PROGRAMS[ck] = (env, _episodes_program(env, step_fn, chunk, perturbed))
  prog = _PROGRAMS[ck][1]
  n_chunks = -(-n_steps // chunk)

  def run(qpos0, qvel0, keys, *plant):
    state = prog.blank_state(carry0, qpos0, qvel0, keys, *plant)
    outs = []
    for j in range(n_chunks):
      state, out = prog.run(consts, carry0, np.int32(j), qpos0, qvel0, keys, state, *plant)
      outs.append(out)
    if n_chunks == 1 and chunk == n_steps:
      return outs[0]
    joined = {k: np.concatenate([np.asarray(o[k]) for o in outs], axis=1)[:, :n_steps] for k in outs[0] if k != "qpos0"}
    joined["qpos0"] = np.asarray(outs[0]["qpos0"])
    return joined

  if perturbed:
    return lambda qpos0, qvel0, keys, perturbation: run(qpos0, qvel0, keys, perturbation)
  return lambda qpos0, qvel0, keys: run(qpos0, qvel0, keys)


def _episodes_program(env, step_fn, n_steps: int, perturbed: bool = False):
  """``prog.run(consts, carry0, chunk, q0, v0, keys, state[, plant]) -> (state, out)``: ``n_steps``
  control steps of every episode, from its start (``chunk`` 0) or from ``state`` (the states the
  previous chunk returned); ``prog.blank_state(carry0, q0, v0, keys[, plant])`` is the placeholder
  ``state`` of chunk 0."""

  def start(carry0, q0, v0, k, plant=None):
    if plant is not None:  # the env's own key (sensor noise) apart from the policy's
      s = env.reset_to(q0, v0, perturbation=plant, key=jax.random.fold_in(k, 1))
    elif getattr(env, "perturbable", False):  # its nominal plant, each episode its own noise
      s = env.reset_to(q0, v0, key=jax.random.fold_in(k, 1))
    else:
      s = env.reset_to(q0, v0)
    return s, jnp.float32(1.0), carry0

  def one(consts, carry0, chunk, q0, v0, k, state, plant=None):
    first = start(carry0, q0, v0, k, plant)
    fresh = chunk == 0
    state = jax.tree.map(lambda a, b: jnp.where(fresh, a, b), first, state)
    # chunk 0 splits the episode's key as a one-chunk rollout does; later chunks fold their index in
    k_chunk = jnp.where(fresh, k, jax.random.fold_in(k, chunk))

    def body(carry, kk):
      s, alive, c = carry
      a, c = step_fn(consts, s.obs, kk, c)
      a = jnp.clip(a, -1.0, 1.0)
      s2 = env.step(s, a)
      s2 = jax.tree.map(lambda new, old: jnp.where(alive > 0, new, old), s2, s)
      out = dict(
        qpos=s2.data.qpos,
        qvel=s2.data.qvel,
        action=a,
        reward=s2.reward * alive,
        done=s2.done * alive,
        alive=alive,
      )
      return (s2, alive * (1.0 - s2.done), c), out

    state, out = jax.lax.scan(body, state, jax.random.split(k_chunk, n_steps))
    out["qpos0"] = first[0].data.qpos
    return state, out

  axes = (None, None, None, 0, 0, 0, 0) + ((0,) if perturbed else ())
  start_axes = (None, 0, 0, 0) + ((0,) if perturbed else ())
  vstart = jax.vmap(start, in_axes=start_axes)
  blanks: dict[Any, Any] = {}

  def blank_state(carry0, q0, v0, keys, *plant):
    # host zeros in the layout of the batch's states: no program runs for the placeholder
    sig = tuple(
      (np.shape(x), str(getattr(x, "dtype", type(x)))) for x in jax.tree.leaves((carry0, q0, v0, keys, plant))
    )
    if sig not in blanks:
      shapes = jax.eval_shape(vstart, carry0, q0, v0, keys, *plant)
      blanks[sig] = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), shapes)
    return blanks[sig]

  return _Program(jax.jit(jax.vmap(one, in_axes=axes)), blank_state)


class _Program(NamedTuple):
  """A compiled chunk of episodes and the placeholder state its first chunk takes."""

  run: Any
  blank_state: Any


def upright(env, qpos) -> np.ndarray:
  """Upright per state ``(...)``: single pole |θ| < UPRIGHT_RAD, double pole tip > DOUBLE_TIP_FRACTION × max."""
  if env.family == "double":
    return geometry.tip_height(qpos, env.geometry) > DOUBLE_TIP_FRACTION * env.geometry.max_tip_m
  return np.abs(geometry.wrap_angle(qpos[..., 1])) < UPRIGHT_RAD


def final_streak_start(up: np.ndarray) -> np.ndarray:
  """Per episode of ``up (B, T)``, the step index where its final upright streak starts (T if not up at the end)."""
  T = up.shape[1]
  not_up = ~up
  last_bad = np.where(not_up.any(axis=1), T - 1 - np.argmax(not_up[:, ::-1], axis=1), -1)
  return last_bad + 1


def rail_limit_m(env) -> float:
  """Where the cart meets the rail: the joint limit, or the rail end rule's distance where the env has one."""
  return float(env.config.rail_limit_m if env.config.end_at_rail else env.mj_model.jnt_range[0, 1])


def at_rail(env, qpos, limit_m: float | None = None) -> np.ndarray:
  """Per episode of ``qpos (B, T, nq)``: the cart came within RAIL_MARGIN_M of the rail (``limit_m``, default
  :func:`rail_limit_m`)."""
  lim = rail_limit_m(env) if limit_m is None else limit_m
  return np.any(np.abs(qpos[..., 0]) >= lim - RAIL_MARGIN_M, axis=1)


def hold_result(env, traj: dict[str, np.ndarray], hold_s: float) -> dict[str, Any]:
  """The hold test: tip > 0.95 × max continuously for the final ``hold_s`` and never at the rail.

  ``traj`` as :func:`episodes_fn` returns it (qpos (B, T, 3)).
  """
  q = traj["qpos"]
  B, T = q.shape[:2]
  start = final_streak_start(upright(env, q) & (traj["alive"] > 0))
  held_s = (T - start) * env.dt
  rail = at_rail(env, q, limit_m=float(env.mj_model.jnt_range[0, 1]))
  ok = (held_s >= hold_s - 1e-9) & ~rail
  return {
    "hold_seconds": hold_s,
    "episodes": int(B),
    "seconds": float(T * env.dt),
    "success_rate": float(ok.mean()),
    "rail_rate": float(rail.mean()),
    "median_held_s": float(np.median(held_s)),
    "median_time_to_upright_s": float(np.median(start[ok] * env.dt)) if ok.any() else None,
  }


def score_hold(env, traj, hold_min_s: float):
  """Hold criterion on rollouts (numpy): per episode, upright (``train.evaluate``'s
  criterion: single |θ| < 0.2 rad, double tip height > 0.95 × max) for the
  last ``hold_min_s`` of the episode, never within 1 cm of the rail (or past
  the rail end rule) and never terminated. Returns (ok, held, rail) bool arrays."""
  q = traj["qpos"]
  up = upright(env, q) & (traj["alive"] > 0)
  T = up.shape[1]
  hold = int(round(hold_min_s / env.dt))
  if not 1 <= hold <= T:
    raise ValueError(f"hold_min_s={hold_min_s}: expected in (0, episode length {T * env.dt:.1f} s]")
  held = final_streak_start(up) <= T - hold
  rail = at_rail(env, q)
  ok = held & ~rail & (traj["done"].max(axis=1) == 0)
  return ok, held, rail
