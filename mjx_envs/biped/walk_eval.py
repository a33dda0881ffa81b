"""Evaluate the walking controller on the MJX biped: fall rate, velocity tracking, plot, video.

``python -m mjx_envs.biped.walk_eval --episodes 100 --seconds 20 --seed 0 --out DIR``

One vmapped MJX batch: each episode has its own command (forward speed, and
lateral speed / yaw rate if asked for), floor friction (the MJX model is
vmapped over ``geom_friction``), perturbed start and one horizontal push on
the base, drawn by :func:`mjx_envs.biped.rollout.sample_episodes` (the recorder
draws the same episodes from the same seed). A fall is base height < 0.35 m or
tilt > 45° (:func:`mjx_envs.biped.rollout.fallen`); a fallen episode is frozen
from then on. Writes ``DIR/walk_eval.json`` (atomic), ``DIR/velocity.png`` and
``DIR/walk.mp4`` (or .gif).

:func:`simulate` is the reusable part: a chunked ``lax.scan`` over
``mjx.step`` with the controller in the loop, closed on any velocity source
(truth by default; an estimator can be plugged in as ``velocity_source``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jp
import numpy as np

from mjx_envs._mjx import mjx
from mjx_envs.biped import controller as ctl
from mjx_envs.biped import model as bm
from mjx_envs.biped import rollout
from toolkit import cli, io, video


@dataclasses.dataclass(frozen=True)
class EvalConfig(rollout.EpisodeConfig):
  """The evaluation: the episodes (fields of :class:`~mjx_envs.biped.rollout.EpisodeConfig`), the start's
  perturbation, the tracking window and the outputs."""

  episodes: int = rollout.field(100, "number of episodes (one vmapped batch)")
  out: str = rollout.field("runs/walk_eval", "output folder (JSON, plot, video)")
  init_joint_rad: float = rollout.field(0.05, "σ of the initial joint-angle perturbation, rad")
  init_vel: float = rollout.field(0.1, "σ of the initial base velocity (m/s) and joint rates (rad/s)")
  init_tilt_rad: float = rollout.field(0.03, "σ of the initial base roll and pitch, rad")
  settle_s: float = rollout.field(3.0, "tracking error counts after this time, s (the command ramps at 1 m/s²)")
  vel_bias: float = rollout.field(
    0.0, "constant forward (heading-frame) bias added to the velocity the controller sees, m/s"
  )
  video: bool = rollout.field(True, "render one episode's walk")
  video_episode: int = rollout.field(0, "which episode to render")
  video_fps: int = rollout.field(50, "video frame rate")
  progress: bool = rollout.field(True, "progress bar")

  def validate(self) -> EvalConfig:
    super().validate()
    need = self._need
    for n in ("init_joint_rad", "init_vel", "init_tilt_rad", "settle_s"):
      need(getattr(self, n) >= 0, n, ">= 0")
    need(0 <= self.video_episode < self.episodes, "video_episode", f"in [0, episodes={self.episodes})")
    need(self.video_fps >= 1, "video_fps", ">= 1")
    return self

  def init_sigmas(self) -> tuple[float, float, float]:
    return (self.init_joint_rad, self.init_vel, self.init_tilt_rad)


# --- pure pieces -------------------------------------------------------------------

fallen = rollout.fallen
sample_episodes = rollout.sample_episodes
initial_data = rollout.initial_data


def heading_velocity(qpos: jax.Array, qvel: jax.Array) -> jax.Array:
  """True base velocity in the heading (yaw-only) frame, (3,)."""
  R = ctl.unit_quat_to_mat(qpos[3:7])
  yaw = jp.arctan2(R[1, 0], R[0, 0])
  c, s = jp.cos(yaw), jp.sin(yaw)
  v = qvel[0:3]
  return jp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def measure(m, d, contact_threshold_n: float = 15.0) -> dict[str, jax.Array]:
  """The controller's clean inputs from one MJX ``Data`` (sensors computed at ``d``'s state)."""
  ids = _IDS
  sd = d.sensordata
  force = jp.stack([sd[ids["touch_L"][0]], sd[ids["touch_R"][0]]])
  return {
    "quat": sd[ids["imu_quat"][0] : ids["imu_quat"][1]],
    "gyro": sd[ids["imu_gyro"][0] : ids["imu_gyro"][1]],
    "q": d.qpos[7:13],
    "qd": d.qvel[6:12],
    "contact": (force > contact_threshold_n).astype(jp.float32),
    "time": d.time,
  }


_IDS = bm.ids(bm.load_model())


def truth_velocity(vel_state, meas, d, key):
  """Default velocity source: the true base velocity (world frame)."""
  del meas, key
  return d.qvel[0:3], vel_state


VelocitySource = Callable[[Any, dict[str, jax.Array], Any, jax.Array], tuple[jax.Array, Any]]


def _step_one(mx, wcfg, velocity_source, push_seconds, settle_s, contact_threshold_n, c, k, fr, cmd, pt, pf, ekey):
  """One physics step of one episode with the controller in the loop (vmapped below)."""
  dt = bm.PHYSICS_DT_S
  m = mx.replace(geom_friction=mx.geom_friction.at[:, 0].set(fr))
  d = c["d"]
  meas = measure(m, d, contact_threshold_n)
  v_used, vs = velocity_source(c["vs"], meas, d, jax.random.fold_in(ekey, k))
  tau, cs = ctl.control(wcfg, c["cs"], meas, v_used, cmd)
  t = d.time
  on = (t >= pt) & (t < pt + push_seconds)
  xfrc = d.xfrc_applied.at[1, 0:3].set(jp.where(on, pf, 0.0))
  d2 = mjx.step(m, d.replace(ctrl=tau, xfrc_applied=xfrc))
  alive = c["alive"] & ~fallen(d2.qpos)
  # A fallen episode is frozen (it neither moves nor counts).
  d2 = jax.tree.map(lambda a, b: jp.where(alive, a, b), d2, d)
  cs = jax.tree.map(lambda a, b: jp.where(alive, a, b), cs, c["cs"])
  v_h = heading_velocity(d2.qpos, d2.qvel)
  w = (alive & (t >= settle_s)).astype(jp.float32)
  new = {
    "d": d2,
    "cs": cs,
    "vs": vs,
    "alive": alive,
    "t_fall": jp.where(c["alive"] & ~alive, t + dt, c["t_fall"]),
    "n": c["n"] + w,
    "err": c["err"] + w * jp.abs(v_h[:2] - cmd[:2]),
    "vsum": c["vsum"] + w * v_h[:2],
  }
  out = {"qpos": d2.qpos, "vel_heading": v_h, "vel_used": v_used}
  return new, out


@functools.partial(
  jax.jit,
  static_argnames=(
    "wcfg",
    "velocity_source",
    "push_seconds",
    "settle_s",
    "contact_threshold_n",
    "chunk_steps",
    "record_every",
  ),
)
def _chunk(
  mx, carry, k0, ep, *, wcfg, velocity_source, push_seconds, settle_s, contact_threshold_n, chunk_steps, record_every
):
  """``chunk_steps`` steps of the batch; keeps every ``record_every``-th step's outputs."""
  step = functools.partial(_step_one, mx, wcfg, velocity_source, push_seconds, settle_s, contact_threshold_n)
  vstep = jax.vmap(step, in_axes=(0, None, 0, 0, 0, 0, 0))

  def body(c, k):
    return vstep(c, k, ep["friction"], ep["command"], ep["push_time_s"], ep["push_force_n"], ep["key"])

  return rollout.scan_chunk(body, carry, k0, chunk_steps, record_every)


def simulate(
  mx,
  d0,
  commands: jax.Array,
  n_steps: int,
  *,
  wcfg: ctl.WalkerConfig = ctl.WalkerConfig(),
  friction: jax.Array | None = None,
  push_time_s: jax.Array | None = None,
  push_force_n: jax.Array | None = None,
  push_seconds: float = 0.1,
  velocity_source: VelocitySource = None,
  vel_state0: Any = None,
  key: jax.Array | None = None,
  settle_s: float = 3.0,
  chunk_steps: int = 1000,
  record_every: int = 20,
  progress: bool = False,
  contact_threshold_n: float = 15.0,
) -> dict[str, Any]:
  """Roll a batch of B episodes for ``n_steps`` physics steps with the controller in the loop.

  Args:
    mx: ``mjx.Model`` (shared); ``friction`` (B,) replaces its sliding friction per episode.
    d0: batched ``mjx.Data`` (leading axis B) whose ``sensordata`` matches its state
      (``mjx.forward``, or native ``mj_forward`` as in :func:`initial_data`). The controller
      reads the sensors MuJoCo computed during the previous step (one step = 1 ms late), as
      ``mjx.step`` leaves them, and the joint encoders of the current state.
    commands: (B, 3) (vx, vy, yaw_rate) held for the episode.
    push_time_s, push_force_n: (B,), (B, 3) one push on the base of ``push_seconds``.
    velocity_source: ``(vel_state, meas, d, key) -> (base_vel_world (3,), vel_state)``
      per episode; the controller runs on what it returns. A hashable function (it is a
      static argument of the compiled chunk). Default :func:`truth_velocity`.
    vel_state0: its initial state, batched (leading axis B), or None.
    key: seeds the velocity source's per-step keys (one per episode).
    settle_s: tracking errors are accumulated after this time.
    record_every: traces are kept every this many steps.

  The chunk is compiled once per (config, velocity source, shapes) and reused by
  later calls with the same static arguments, so a rerun costs only its run time.

  Returns a dict of numpy arrays: ``qpos`` (T, B, 13), ``vel_heading`` (T, B, 3)
  (truth), ``vel_used`` (T, B, 3) (what the controller got, world frame),
  ``time`` (T,) at the recorded steps; per episode ``alive`` (B,), ``t_fall_s``
  (B,) (= the horizon if it did not fall), ``err_vx`` / ``err_vy`` (B,) mean
  |v − v_cmd| in the heading frame after ``settle_s`` while upright,
  ``mean_vx`` / ``mean_vy`` (B,) mean heading-frame velocity over that window;
  and ``final`` (the last carry, device arrays).
  """
  B = commands.shape[0]
  dt = bm.PHYSICS_DT_S
  velocity_source = truth_velocity if velocity_source is None else velocity_source
  key = jax.random.PRNGKey(0) if key is None else key
  ep = {
    "command": jp.asarray(commands, jp.float32),
    "friction": (jp.full((B,), mx.geom_friction[0, 0]) if friction is None else jp.asarray(friction, jp.float32)),
    "push_time_s": (jp.full((B,), jp.inf) if push_time_s is None else jp.asarray(push_time_s, jp.float32)),
    "push_force_n": (jp.zeros((B, 3)) if push_force_n is None else jp.asarray(push_force_n, jp.float32)),
    "key": jax.random.split(key, B),
  }
  chunk_steps = max(record_every, (chunk_steps // record_every) * record_every)
  static = dict(
    wcfg=wcfg,
    velocity_source=velocity_source,
    push_seconds=float(push_seconds),
    settle_s=float(settle_s),
    contact_threshold_n=float(contact_threshold_n),
    chunk_steps=chunk_steps,
    record_every=record_every,
  )
  carry = {
    "d": d0,
    "cs": jax.vmap(lambda _: ctl.init_state(wcfg))(jp.arange(B)),
    "vs": vel_state0,
    "alive": jp.ones((B,), bool),
    "t_fall": jp.full((B,), n_steps * dt, jp.float32),
    "n": jp.zeros((B,)),
    "err": jp.zeros((B, 2)),
    "vsum": jp.zeros((B, 2)),
  }
  n_chunks = -(-n_steps // chunk_steps)
  bar = None
  if progress:
    from tqdm.auto import tqdm

    bar = tqdm(total=round(n_chunks * chunk_steps * dt, 6), unit="sim s", desc="walk", leave=False)
  traces = []
  chunk_fn = functools.partial(_chunk, mx, ep=ep, **static)
  chunks = rollout.run_chunks(chunk_fn, carry, n_steps, chunk_steps)
  for _, _, carry, outs in chunks:
    traces.append(outs)
    if bar is not None:
      bar.update(chunk_steps * dt)
      bar.set_postfix(fallen=int(B - np.asarray(carry["alive"]).sum()))
  if bar is not None:
    bar.close()
  tr = {k: np.concatenate([t[k] for t in traces])[: n_steps // record_every] for k in traces[0]}
  n = np.maximum(np.asarray(carry["n"]), 1.0)
  err = np.asarray(carry["err"]) / n[:, None]
  vmean = np.asarray(carry["vsum"]) / n[:, None]
  valid = np.asarray(carry["n"]) > 0
  tr.update(
    time=(np.arange(tr["qpos"].shape[0]) + 1) * record_every * dt,
    alive=np.asarray(carry["alive"]),
    t_fall_s=np.asarray(carry["t_fall"]),
    err_vx=np.where(valid, err[:, 0], np.nan),
    err_vy=np.where(valid, err[:, 1], np.nan),
    mean_vx=np.where(valid, vmean[:, 0], np.nan),
    mean_vy=np.where(valid, vmean[:, 1], np.nan),
    final=carry,
  )
  return tr


# --- impure shell ------------------------------------------------------------------


def biased_velocity(vel_state, meas, d, key):
  """A velocity source: truth plus a per-episode bias ``vel_state`` (3,) in the heading frame.

  (A world-frame bias would turn with the robot's heading drift; in the heading frame it
  stays "+b m/s forward" for the whole episode.)
  """
  del meas, key
  R = ctl.unit_quat_to_mat(d.qpos[3:7])
  yaw = jp.arctan2(R[1, 0], R[0, 0])
  c, s = jp.cos(yaw), jp.sin(yaw)
  b = jp.stack([c * vel_state[0] - s * vel_state[1], s * vel_state[0] + c * vel_state[1], vel_state[2]])
  return d.qvel[0:3] + b, vel_state


def evaluate(cfg: EvalConfig, wcfg: ctl.WalkerConfig = ctl.WalkerConfig()) -> dict[str, Any]:
  """Run the batch; returns results (JSON-able) and the traces (under ``_traces``)."""
  cfg = cfg.validate()
  wcfg = wcfg.validate()
  ep = sample_episodes(cfg)
  m = bm.load_model()
  t0 = time.perf_counter()
  mx, d0 = initial_data(m, ep)
  bias = np.zeros((cfg.episodes, 3), np.float32)
  bias[:, 0] = cfg.vel_bias
  n_steps = int(round(cfg.seconds / bm.PHYSICS_DT_S))
  record_every = max(1, int(round(1.0 / (cfg.video_fps * bm.PHYSICS_DT_S))))
  tr = simulate(
    mx,
    d0,
    jp.asarray(ep["command"], jp.float32),
    n_steps,
    wcfg=wcfg,
    friction=jp.asarray(ep["friction"], jp.float32),
    push_time_s=jp.asarray(ep["push_time_s"], jp.float32),
    push_force_n=jp.asarray(ep["push_force_n"], jp.float32),
    push_seconds=cfg.push_seconds,
    velocity_source=biased_velocity,
    vel_state0=jp.asarray(bias),
    settle_s=cfg.settle_s,
    chunk_steps=int(round(cfg.chunk_seconds / bm.PHYSICS_DT_S)),
    record_every=record_every,
    progress=cfg.progress,
  )
  wall = time.perf_counter() - t0
  alive = tr["alive"]
  fell = ~alive
  yaw_end = np.array(
    [
      float(np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)))
      for q in tr["qpos"][-1, :, 3:7]
    ]
  )
  res = {
    "episodes": cfg.episodes,
    "seconds": cfg.seconds,
    "seed": cfg.seed,
    "fell": int(fell.sum()),
    "fall_rate": float(fell.mean()),
    "fallen_episodes": [int(i) for i in np.nonzero(fell)[0]],
    "t_fall_s": {str(int(i)): float(tr["t_fall_s"][i]) for i in np.nonzero(fell)[0]},
    # per-step |v − v_cmd| (includes the within-step sway: ±0.25 m/s laterally) and the
    # error of each episode's mean velocity over the window
    "mean_abs_vx_err_mps": float(np.nanmean(tr["err_vx"])),
    "max_abs_vx_err_mps": float(np.nanmax(tr["err_vx"])),
    "mean_abs_vy_err_mps": float(np.nanmean(tr["err_vy"])),
    "mean_abs_stepavg_vx_err_mps": float(np.nanmean(np.abs(tr["mean_vx"] - ep["command"][:, 0]))),
    "mean_abs_stepavg_vy_err_mps": float(np.nanmean(np.abs(tr["mean_vy"] - ep["command"][:, 1]))),
    "fallen_commands": {str(int(i)): ep["command"][i].tolist() for i in np.nonzero(fell)[0]},
    "fallen_friction": {str(int(i)): float(ep["friction"][i]) for i in np.nonzero(fell)[0]},
    "mean_abs_heading_change_deg": float(np.degrees(np.abs(yaw_end[alive])).mean()) if alive.any() else None,
    "error_window": f"t >= {cfg.settle_s} s while upright; heading frame; truth velocity",
    "wall_s": wall,
    "sim_steps": n_steps * cfg.episodes,
    "config": dataclasses.asdict(cfg),
    "walker_config": dataclasses.asdict(wcfg),
    "command": " ".join(["python -m mjx_envs.biped.walk_eval"] + sys.argv[1:]),
  }
  res["_traces"] = tr
  res["_episodes"] = ep
  return res


def plot_velocity(res: dict[str, Any], path: str, n_show: int = 6) -> str:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  tr, ep = res["_traces"], res["_episodes"]
  t, vh = tr["time"], tr["vel_heading"]
  fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
  order = np.argsort(ep["command"][:, 0])
  show = order[np.linspace(0, len(order) - 1, min(n_show, len(order))).astype(int)]
  k = max(1, int(round(0.5 / (t[1] - t[0])))) if len(t) > 1 else 1  # 0.5 s trailing mean
  k = min(k, len(t))  # a run shorter than the window: the mean of what there is
  for i, b in enumerate(show):
    col = f"C{i}"
    a1.plot(t, vh[:, b, 0], color=col, alpha=0.25, lw=0.6)
    cs = np.cumsum(np.concatenate([[0.0], vh[:, b, 0]]))
    sm = (cs[k:] - cs[:-k]) / k  # trailing 0.5 s mean
    sm = np.concatenate([np.full(k - 1, np.nan), sm])
    a1.plot(t, sm, color=col, lw=1.5, label=f"ep {b}: cmd {ep['command'][b, 0]:.2f} m/s")
    a1.axhline(ep["command"][b, 0], color=col, ls="--", lw=1)
  a1.set_xlabel("time, s")
  a1.set_ylabel("forward velocity (heading frame), m/s")
  a1.set_title("commanded (dashed) vs actual (faint: raw, bold: trailing 0.5 s mean)")
  a1.legend(fontsize=7, loc="lower right")
  ok = tr["alive"]
  a2.scatter(ep["command"][ok, 0], tr["mean_vx"][ok], s=12, label="upright")
  if (~ok).any():
    a2.scatter(ep["command"][~ok, 0], tr["mean_vx"][~ok], s=14, marker="x", color="r", label="fell")
  lo, hi = ep["command"][:, 0].min(), ep["command"][:, 0].max()
  a2.plot([lo, hi], [lo, hi], "k--", lw=1)
  a2.set_xlabel("commanded vx, m/s")
  a2.set_ylabel(f"mean actual vx (t ≥ {res['config']['settle_s']} s), m/s")
  a2.set_title(f"{res['episodes']} episodes, fall rate {100 * res['fall_rate']:.0f} %")
  a2.legend(fontsize=8)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)
  return path


def main(argv: Sequence[str] | None = None) -> int:
  try:
    cfg = cli.parse(
      EvalConfig, EvalConfig(), argv, prog="python -m mjx_envs.biped.walk_eval", description=__doc__.split("\n\n")[0]
    ).validate()
  except ValueError as e:
    print(f"python -m mjx_envs.biped.walk_eval: error: {e}", file=sys.stderr)
    return 2
  os.makedirs(cfg.out, exist_ok=True)
  res = evaluate(cfg)
  out = {k: v for k, v in res.items() if not k.startswith("_")}
  out["plot"] = plot_velocity(res, os.path.join(cfg.out, "velocity.png"))
  if cfg.video:
    why = video.render_available()
    if why is None:
      b = cfg.video_episode
      qpos = res["_traces"]["qpos"][:, b]
      dt_rec = float(res["_traces"]["time"][1] - res["_traces"]["time"][0])
      out["video"] = video.render_qpos(
        bm.load_model(), qpos, dt_rec, os.path.join(cfg.out, "walk.mp4"), fps=cfg.video_fps, camera="track"
      )
      out["video_episode"] = {
        "episode": b,
        "command": res["_episodes"]["command"][b].tolist(),
        "friction": float(res["_episodes"]["friction"][b]),
        "fell": b in out["fallen_episodes"],
      }
    else:
      out["video"] = None
      print(f"no video: {why}", file=sys.stderr)
  io.write_json(os.path.join(cfg.out, "walk_eval.json"), out)
  print(
    f"{cfg.episodes} episodes × {cfg.seconds:g} s: fell {out['fell']} "
    f"(fall rate {100 * out['fall_rate']:.1f} %); mean |vx − vx_cmd| {out['mean_abs_vx_err_mps']:.3f} m/s "
    f"(episode mean {out['mean_abs_stepavg_vx_err_mps']:.3f}), mean |vy − vy_cmd| "
    f"{out['mean_abs_vy_err_mps']:.3f} m/s (episode mean {out['mean_abs_stepavg_vy_err_mps']:.3f}) "
    f"after {cfg.settle_s:g} s; wall {out['wall_s']:.0f} s "
    f"incl. compile; wrote {cfg.out}/walk_eval.json, {out['plot']}" + (f", {out['video']}" if out.get("video") else "")
  )
  return 0


if __name__ == "__main__":
  sys.exit(main())
