"""Model-based walking controller for the point-foot biped (pure JAX, jit/vmap-able).

A Raibert-style gait with a fixed step period:

* **Stance leg** (the foot on the ground): the hip pitch and abduction joints
  hold the torso's pitch and roll (eq. C2), net of the reaction of the swing
  leg's hip torques on the torso; the knee holds the base height with a
  virtual vertical spring-damper mapped through the leg Jacobian (eq. C3).
  The base height comes from the stance leg's kinematics (flat ground), not
  from the simulator.
* **Swing leg**: the foot is placed, in the heading frame, at
  ``v·T/2 + k·(v − v_cmd)`` from the centre of mass (eq. C1, sagittal and
  lateral; the lateral term is what balances a point-foot biped sideways),
  along a smooth lift-and-place path, tracked by joint PD on the analytic
  inverse kinematics of the 3-joint leg (:func:`leg_ik`).
* The legs swap on touchdown of the swing foot (contact flag after half a
  step) or at ``max_phase`` step periods. The gait starts with ``stand_s`` of
  double support and a short first step (``first_step_s``), which lets the COM
  fall toward the swing side just enough to join the periodic lateral gait.

The only inputs are the IMU orientation and rate, the joint encoders, the
contact flags, the time and the body velocity ``base_vel_world`` (truth or an
estimate), so the loop can be closed on an estimator.

Frames: *body* = base/IMU frame; *heading* = the body's yaw only (x forward
on the floor, z up); world z up. Leg index 0 = left (+y), 1 = right.
Equations are numbered C1–C4 in the comments.
"""

from __future__ import annotations

import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jp

from mjx_envs.biped import model as bm
from toolkit import rotations

# --- leg geometry (from assets/biped.xml; the joint layout is fixed) ---------
ABAD_POS_BODY_M = ((0.0014, 0.095, -0.0778), (0.0014, -0.095, -0.0778))  # abduction axis origin
HIP_X_ABAD_M = -0.071  # hip pitch axis from the abduction axis, along x (y offset cancels)
THIGH_XZ_M = (-0.15, -0.2598)  # hip -> knee at zero angles (its ±0.019 y cancels the hip's)
SHANK_XZ_M = (0.15, -0.26)  # knee -> foot centre at zero angles
L1_M = math.hypot(*THIGH_XZ_M)
L2_M = math.hypot(*SHANK_XZ_M)
# Angle from the thigh to the shank at zero knee: the knee is straight at q_knee = KNEE_STRAIGHT.
_PSI_T = math.atan2(THIGH_XZ_M[1], THIGH_XZ_M[0])
_PSI_S = math.atan2(SHANK_XZ_M[1], SHANK_XZ_M[0])
KNEE_STRAIGHT_RAD = _PSI_S - _PSI_T
GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class WalkerConfig:
  """Gait and gains. Units in the field names or comments; torques in N·m."""

  step_period_s: float = 0.26  # nominal duration of one step (one stance phase)
  stand_s: float = 0.06  # double support at the start (both legs as stance legs),
  # so both feet are loaded before the first lift-off
  first_step_s: float = 0.15  # the first step from rest is short: it lets the COM
  # fall toward the swing side just enough to join the gait
  min_touchdown_phase: float = 0.5  # swing-foot contact counts as touchdown after this phase
  max_phase: float = 1.3  # forced leg swap after this many step periods
  base_height_m: float = 0.60  # desired base (IMU) height above the floor
  swing_height_m: float = 0.07  # apex of the swing foot above the floor
  swing_push_m: float = 0.02  # swing target ends this far below the floor (finds it)
  stance_width_m: float = 0.10  # lateral COM-to-foot distance at impact of the P2 orbit
  com_height_m: float = 0.485  # LIP height of the COM above the floor (sets ω = √(g/h))
  com_offset_body_m: tuple[float, float, float] = (-0.067, 0.0, -0.115)  # COM in the body frame
  k_vx: float = 0.7  # eq. C1: sagittal velocity feedback, fraction of deadbeat
  k_vy: float = 0.7  # eq. C1: lateral velocity feedback, fraction of deadbeat
  k_int_per_s: float = 0.15  # eq. C4: placement offset integral gain, m per (m/s)·s
  max_int_offset_m: float = 0.12  # clip of the integral placement offset
  max_step_x_m: float = 0.30  # clip of the foot target from the COM, forward/back
  max_step_y_m: float = 0.25  # clip of the lateral target offset beyond the nominal width
  pitch_kp: float = 150.0  # eq. C2: N·m/rad
  pitch_kd: float = 8.0  # eq. C2: N·m·s/rad
  roll_kp: float = 150.0  # eq. C2: N·m/rad
  roll_kd: float = 8.0  # eq. C2: N·m·s/rad
  pitch_des_rad: float = 0.0  # torso pitch set-point (+ = nose down)
  height_kp: float = 4000.0  # eq. C3: N/m
  height_kd: float = 250.0  # eq. C3: N·s/m
  mass_kg: float = bm.MASS_KG  # gravity feed-forward of eq. C3
  swing_kp: tuple[float, float, float] = (150.0, 150.0, 80.0)  # abad, hip, knee, N·m/rad
  swing_kd: tuple[float, float, float] = (6.0, 6.0, 2.5)  # N·m·s/rad
  vel_filter_tau_s: float = 0.02  # first-order filter of the body velocity input
  cmd_accel_mps2: float = 1.0  # rate limit of the commanded velocity (vx, vy)
  cmd_yaw_accel_radps2: float = 2.0  # rate limit of the commanded yaw rate
  k_yaw_m_per_rad: float = 0.0  # eq. C5: differential step length per rad of heading error
  k_yaw_m_per_radps: float = 0.0  # eq. C5: ... per rad/s of yaw-rate error
  yaw_rate_filter_tau_s: float = 0.35  # first-order filter of heading and yaw rate (eqs. C5, C6)
  max_yaw_step_m: float = 0.05  # clip of the differential step length
  yaw_kp: float = 0.0  # eq. C6: stance-hip yaw torque, N·m/rad of heading error
  yaw_kd: float = 0.0  # eq. C6: ... N·m·s/rad of yaw-rate error
  roll_ff_nm: float = 13.9  # eq. C2: stance abduction feed-forward, the weight moment of
  # the torso and swing leg about the stance abduction axis
  control_dt_s: float = bm.PHYSICS_DT_S  # control period; torques are held in between
  torque_limit_nm: float = bm.TORQUE_LIMIT_NM

  def validate(self) -> WalkerConfig:
    """Raise ValueError naming the first bad field."""

    def bad(name, want):
      raise ValueError(f"WalkerConfig.{name}={getattr(self, name)!r}: expected {want}")

    positive = (
      "step_period_s",
      "first_step_s",
      "base_height_m",
      "com_height_m",
      "mass_kg",
      "control_dt_s",
      "torque_limit_nm",
      "max_phase",
      "vel_filter_tau_s",
      "yaw_rate_filter_tau_s",
      "cmd_accel_mps2",
      "cmd_yaw_accel_radps2",
    )
    nonneg = (
      "swing_height_m",
      "swing_push_m",
      "stance_width_m",
      "k_vx",
      "k_vy",
      "max_step_x_m",
      "max_step_y_m",
      "pitch_kp",
      "pitch_kd",
      "roll_kp",
      "roll_kd",
      "height_kp",
      "height_kd",
      "stand_s",
      "max_yaw_step_m",
      "yaw_kp",
      "yaw_kd",
      "roll_ff_nm",
      "k_int_per_s",
      "max_int_offset_m",
    )
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      vals = v if isinstance(v, tuple) else (v,)
      if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in vals):
        bad(f.name, "finite number(s)")
    for n in positive:
      if not getattr(self, n) > 0:
        bad(n, "> 0")
    for n in nonneg:
      if not getattr(self, n) >= 0:
        bad(n, ">= 0")
    for n in ("swing_kp", "swing_kd", "com_offset_body_m"):
      if len(getattr(self, n)) != 3:
        bad(n, "3 values")
    for n in ("swing_kp", "swing_kd"):
      if min(getattr(self, n)) < 0:
        bad(n, "values >= 0")
    if not 0.0 <= self.min_touchdown_phase < self.max_phase:
      bad("min_touchdown_phase", f"in [0, max_phase={self.max_phase})")
    if not 0.3 <= self.base_height_m <= L1_M + L2_M + 0.0778:
      bad("base_height_m", f"in [0.3, {L1_M + L2_M + 0.0778:.3f}] m (the leg's reach)")
    if self.control_dt_s < bm.PHYSICS_DT_S * 0.999:
      bad("control_dt_s", f">= the physics step {bm.PHYSICS_DT_S} s")
    if self.torque_limit_nm > bm.TORQUE_LIMIT_NM:
      bad("torque_limit_nm", f"<= the motors' {bm.TORQUE_LIMIT_NM} N·m")
    return self


class ControllerState(flax.struct.PyTreeNode):
  """Carried between calls (all arrays; float32 or int32)."""

  stance: jax.Array  # () int32: 0 = left foot is the stance foot, 1 = right
  t_touchdown_s: jax.Array  # () time of the last leg swap
  swing_start_h: jax.Array  # (3,) swing foot at lift-off, heading frame, from the base origin
  cmd_filt: jax.Array  # (3,) rate-limited command (vx, vy, yaw_rate)
  vel_filt_h: jax.Array  # (3,) filtered body velocity, heading frame
  tau_hold: jax.Array  # (6,) torques held between control updates
  t_next_control_s: jax.Array  # () time of the next control update
  t_last_s: jax.Array  # () time of the last call (for filters; -1 before the first)
  steps: jax.Array  # () int32: leg swaps so far
  place_offset: jax.Array  # (2,) integral foot-placement offset (eq. C4), heading frame, m
  yaw_des_rad: jax.Array  # () heading set-point, integrated from the yaw-rate command
  yaw_rate_filt: jax.Array  # () filtered yaw rate, rad/s
  yaw_filt_rad: jax.Array  # () filtered heading, rad


def init_state(cfg: WalkerConfig) -> ControllerState:
  """Start in double support (``stand_s``); the first stance foot is chosen when it ends."""
  del cfg
  nominal = jp.asarray(foot_pos_body(jp.zeros(3), 1))
  return ControllerState(
    stance=jp.zeros((), jp.int32),
    t_touchdown_s=jp.zeros(()),
    swing_start_h=nominal,
    cmd_filt=jp.zeros(3),
    vel_filt_h=jp.zeros(3),
    tau_hold=jp.zeros(6),
    t_next_control_s=jp.zeros(()),
    t_last_s=-jp.ones(()),
    steps=jp.zeros((), jp.int32),
    place_offset=jp.zeros(2),
    yaw_des_rad=jp.zeros(()),
    yaw_rate_filt=jp.zeros(()),
    yaw_filt_rad=jp.zeros(()),
  )


# --- kinematics ----------------------------------------------------------------


def _ry(v_xz, ang):
  """Rotate an (x, z) vector about y by ``ang`` (MuJoCo's sign: +ang moves +z toward +x)."""
  c, s = jp.cos(ang), jp.sin(ang)
  return jp.stack([v_xz[0] * c + v_xz[1] * s, -v_xz[0] * s + v_xz[1] * c])


def foot_pos_body(q_leg: jax.Array, leg: int) -> jax.Array:
  """Foot-centre position (3,) in the body frame from (abad, hip, knee) of leg 0 (L) / 1 (R); ``leg`` may be traced."""
  qa, qh, qk = q_leg[0], q_leg[1], q_leg[2]
  g = jp.asarray(THIGH_XZ_M) + _ry(jp.asarray(SHANK_XZ_M), qk)
  f = _ry(g, qh)
  x, z = HIP_X_ABAD_M + f[0], f[1]
  return jp.asarray(ABAD_POS_BODY_M)[leg] + jp.stack([x, -jp.sin(qa) * z, jp.cos(qa) * z])


def foot_jacobian_body(q_leg: jax.Array, leg: int) -> jax.Array:
  """d foot_pos_body / d q_leg, (3, 3)."""
  return jax.jacfwd(lambda q: foot_pos_body(q, leg))(q_leg)


def leg_ik(p_body: jax.Array, leg: int) -> jax.Array:
  """(abad, hip, knee) that put the foot centre at ``p_body`` (3,), knee bent backward.

  Abduction first: the foot stays in the leg plane through the abduction
  axis (the thigh's y offset cancels the hip's), so the abduction angle is
  that of the foot about the x axis; then a 2-link sagittal chain. Targets
  out of reach are pulled onto the reachable annulus.
  """
  d = p_body - jp.asarray(ABAD_POS_BODY_M)[leg]
  r = jp.sqrt(d[1] ** 2 + d[2] ** 2)
  qa = jp.arctan2(d[1], -d[2])
  fx, fz = d[0] - HIP_X_ABAD_M, -r  # foot from the hip in the abad frame
  L = jp.sqrt(fx**2 + fz**2)
  L = jp.clip(L, abs(L1_M - L2_M) + 0.05, L1_M + L2_M - 1e-3)
  c = jp.clip((L**2 - L1_M**2 - L2_M**2) / (2 * L1_M * L2_M), -1.0, 1.0)
  qk = KNEE_STRAIGHT_RAD - jp.arccos(c)
  g = jp.asarray(THIGH_XZ_M) + _ry(jp.asarray(SHANK_XZ_M), qk)
  qh = jp.arctan2(g[1], g[0]) - jp.arctan2(fz, fx)
  qh = jp.mod(qh + jp.pi, 2 * jp.pi) - jp.pi
  return jp.stack([qa, qh, qk])


# The rotation helpers live in toolkit.rotations; ``quat_to_mat`` stays importable from here.
quat_to_mat = rotations.quat_to_mat


def unit_quat_to_mat(q: jax.Array) -> jax.Array:
  """World<-body rotation of a measured (w, x, y, z) quaternion, normalised first (sensor noise)."""
  return rotations.quat_to_mat(q / jp.linalg.norm(q))


def _rz(yaw):
  c, s = jp.cos(yaw), jp.sin(yaw)
  z, o = jp.zeros_like(yaw), jp.ones_like(yaw)
  return jp.array([[c, -s, z], [s, c, z], [z, z, o]])


def _smooth(s):
  return s * s * (3 - 2 * s)


# --- the controller --------------------------------------------------------------


def control(
  cfg: WalkerConfig, cs: ControllerState, meas: dict[str, jax.Array], base_vel_world: jax.Array, command: jax.Array
) -> tuple[jax.Array, ControllerState]:
  """One control call: (torques (6,), new state); see :func:`control_with_info`."""
  tau, new, _ = control_with_info(cfg, cs, meas, base_vel_world, command)
  return tau, new


def control_with_info(
  cfg: WalkerConfig, cs: ControllerState, meas: dict[str, jax.Array], base_vel_world: jax.Array, command: jax.Array
):
  """One control call: (torques (6,) in JOINTS order, clipped; new state).

  ``meas``: ``quat`` (4, wxyz world<-body), ``gyro`` (3, rad/s body), ``q``,
  ``qd`` (6), ``contact`` (2, 0/1 left/right), ``time`` (s). ``command`` =
  (vx m/s, vy m/s in the heading frame, yaw rate rad/s). Torques are
  recomputed every ``control_dt_s`` and held (zero-order) in between.
  Returns (torques, new state, info) where info holds the controller's
  internal signals (phase, height estimate, swing target, ...), for logs.
  """
  f32 = jp.float32
  t = jp.asarray(meas["time"], f32)
  q = jp.asarray(meas["q"], f32).reshape(2, 3)
  qd = jp.asarray(meas["qd"], f32).reshape(2, 3)
  contact = jp.asarray(meas["contact"], f32) > 0.5
  command = jp.asarray(command, f32)
  v_world = jp.asarray(base_vel_world, f32)

  # Orientation: world<-body = Rz(yaw) R_hb, R_hb = Ry(pitch) Rx(roll).
  R = unit_quat_to_mat(jp.asarray(meas["quat"], f32))
  yaw = jp.arctan2(R[1, 0], R[0, 0])
  R_hb = _rz(yaw).T @ R
  pitch = jp.arcsin(jp.clip(-R_hb[2, 0], -1.0, 1.0))
  roll = jp.arctan2(R_hb[2, 1], R_hb[2, 2])
  omega_h = R_hb @ jp.asarray(meas["gyro"], f32)

  # Filters (first order on the velocity; rate limit on the command).
  dt = jp.where(cs.t_last_s < 0, 0.0, jp.maximum(t - cs.t_last_s, 0.0))
  v_h = _rz(yaw).T @ v_world
  a = jp.where(cs.t_last_s < 0, 1.0, dt / (cfg.vel_filter_tau_s + dt))
  vel_h = cs.vel_filt_h + a * (v_h - cs.vel_filt_h)
  standing = (cs.steps == 0) & (t < cfg.stand_s)
  lim = jp.array([cfg.cmd_accel_mps2, cfg.cmd_accel_mps2, cfg.cmd_yaw_accel_radps2]) * dt
  cmd = cs.cmd_filt + jp.clip(command - cs.cmd_filt, -lim, lim)
  cmd = jp.where(standing, cs.cmd_filt, cmd)  # the command ramp starts with the first step

  # Phase and leg swap.
  stance = cs.stance
  T_now = jp.where(cs.steps == 0, cfg.first_step_s, cfg.step_period_s)
  phase = (t - cs.t_touchdown_s) / T_now
  swing_contact = jp.where(stance == 0, contact[1], contact[0])
  # The first stance foot is the one the COM is moving toward (lifting the other one then
  # decelerates the sideways drift instead of adding to it).
  stance = jp.where(standing, jp.where(vel_h[1] < 0, 1, 0), stance).astype(jp.int32)
  swap = ((phase >= cfg.min_touchdown_phase) & swing_contact) | (phase >= cfg.max_phase)
  swap = swap & ~standing
  stance = jp.where(swap, 1 - stance, stance)
  t_td = jp.where(swap | standing, t, cs.t_touchdown_s)
  phase = jp.where(swap | standing, 0.0, phase)
  sw = 1 - stance
  sw_right = sw == 1

  q_st = q[stance]
  q_sw, qd_sw = q[sw], qd[sw]
  p_st_b = foot_pos_body(q_st, stance)
  p_sw_b = foot_pos_body(q_sw, sw)
  J_st = foot_jacobian_body(q_st, stance)
  p_st_h = R_hb @ p_st_b
  p_sw_h = R_hb @ p_sw_b
  swing_start = jp.where(swap | standing, p_sw_h, cs.swing_start_h)
  T_now = jp.where(swap, cfg.step_period_s, T_now)

  # Height from the stance leg (flat floor): foot centre is FOOT_RADIUS above it.
  height = -p_st_h[2] + bm.FOOT_RADIUS_M
  com_h = R_hb @ jp.asarray(cfg.com_offset_body_m, f32)

  # eq. C1: swing-foot target, heading frame (H-LIP step-to-step placement).
  T = cfg.step_period_s
  w = math.sqrt(GRAVITY / cfg.com_height_m)
  ch, sh = math.cosh(w * T), math.sinh(w * T)
  th_half = math.tanh(w * T / 2)
  # COM from the stance foot now, and its LIP prediction at the end of the step.
  p_c = com_h[:2] - p_st_h[:2]
  v_c = (vel_h + jp.cross(omega_h, com_h))[:2]  # COM velocity (legs' motion neglected)
  t_rem = jp.maximum(T_now - phase * T_now, 0.0)
  c_r, s_r = jp.cosh(w * t_rem), jp.sinh(w * t_rem)
  p_pre = p_c * c_r + v_c / w * s_r
  v_pre = p_c * w * s_r + v_c * c_r
  # Orbit: pre-impact velocity of the period-1 (sagittal) / period-2 (lateral) LIP gait.
  side_new = jp.where(sw_right, 1.0, -1.0)  # +1: the foot being placed is the right one
  b = cfg.stance_width_m * w * th_half  # lateral velocity at impact of the P2 orbit
  v_orbit = w * T / (2 * th_half) * cmd[:2]
  v_star_now = v_orbit + jp.stack([0.0, -side_new * b])
  v_star_next = v_orbit + jp.stack([0.0, side_new * b])
  u_orbit = (v_star_now * ch - v_star_next) / (w * sh)
  k_fb = jp.array([cfg.k_vx, cfg.k_vy]) * ch / (w * sh)
  # eq. C4: an integral of the velocity error moves the placement (model error, slopes).
  # It integrates only once the command ramp has finished (no wind-up while accelerating).
  ramp_done = (jp.max(jp.abs(command[:2] - cmd[:2])) < 1e-3) & ~standing
  off = cs.place_offset - jp.where(ramp_done, cfg.k_int_per_s * dt, 0.0) * (cmd[:2] - vel_h[:2])
  off = jp.clip(off, -cfg.max_int_offset_m, cfg.max_int_offset_m)
  u = u_orbit + k_fb * (v_pre - v_star_now) + off  # foot from the COM at impact
  u = jp.clip(
    u - jp.stack([0.0, -side_new * cfg.stance_width_m]),
    -jp.array([cfg.max_step_x_m, cfg.max_step_y_m]),
    jp.array([cfg.max_step_x_m, cfg.max_step_y_m]),
  ) + jp.stack([0.0, -side_new * cfg.stance_width_m])
  # eq. C5: heading. Without hip yaw joints and with point feet, yaw moves only through the
  # horizontal floor force's moment about the COM: braking during a left stance (foot at +y)
  # turns the robot left. So a heading error lengthens the placement on one side, shortens
  # it on the other.
  # The heading swings ~±10° within each step (the swing leg's momentum), so the loop acts on
  # a heading and yaw rate filtered over about a step.
  first = cs.t_last_s < 0
  a_y = jp.where(first, 1.0, dt / (cfg.yaw_rate_filter_tau_s + dt))
  d_yaw = jp.mod(yaw - cs.yaw_filt_rad + jp.pi, 2 * jp.pi) - jp.pi
  yaw_f = jp.where(first, yaw, cs.yaw_filt_rad + a_y * d_yaw)
  yaw_rate = cs.yaw_rate_filt + a_y * (omega_h[2] - cs.yaw_rate_filt)
  yaw_des = jp.where(first, yaw, cs.yaw_des_rad + cmd[2] * dt)
  e_yaw = jp.mod(yaw_des - yaw_f + jp.pi, 2 * jp.pi) - jp.pi
  yaw_des = yaw_f + e_yaw  # keep the set-point within pi of the heading
  yaw_f = jp.mod(yaw_f + jp.pi, 2 * jp.pi) - jp.pi
  dx_yaw = -side_new * (cfg.k_yaw_m_per_rad * e_yaw + cfg.k_yaw_m_per_radps * (cmd[2] - yaw_rate))
  u = u + jp.stack([jp.clip(dx_yaw, -cfg.max_yaw_step_m, cfg.max_yaw_step_m), 0.0])
  target_xy = com_h[:2] + (p_pre - p_c) + u  # from the base origin now

  s = jp.clip(phase, 0.0, 1.0)
  z_floor = -(height - bm.FOOT_RADIUS_M)  # floor level of a foot centre, from the base
  xy = swing_start[:2] + (target_xy - swing_start[:2]) * _smooth(s)
  z_start = swing_start[2]
  z = z_start + (z_floor - cfg.swing_push_m - z_start) * _smooth(s) + cfg.swing_height_m * jp.sin(jp.pi * s)
  p_sw_des_h = jp.concatenate([xy, z[None]])
  p_sw_des_b = R_hb.T @ p_sw_des_h
  q_sw_des = leg_ik(p_sw_des_b, sw)
  kp = jp.asarray(cfg.swing_kp, f32)
  kd = jp.asarray(cfg.swing_kd, f32)
  tau_sw = kp * (q_sw_des - q_sw) - kd * qd_sw

  # eq. C3: vertical force of the floor on the robot, through the stance leg (knee only).
  f_z = cfg.mass_kg * GRAVITY + cfg.height_kp * (cfg.base_height_m - height) - cfg.height_kd * v_world[2]
  f_z = jp.maximum(f_z, 0.0)
  f_foot_b = R_hb.T @ jp.array([0.0, 0.0, -1.0]) * f_z  # force of the foot on the floor, body frame
  tau_st = J_st.T @ f_foot_b
  tau_st = tau_st * jp.array([0.0, 0.0, 1.0])
  # eq. C2: torso attitude through the stance hip and abduction, net of the swing leg's reaction.
  tau_pitch = cfg.pitch_kp * (pitch - cfg.pitch_des_rad) + cfg.pitch_kd * omega_h[1]
  tau_roll = cfg.roll_kp * roll + cfg.roll_kd * omega_h[0] + jp.where(sw_right, 1.0, -1.0) * cfg.roll_ff_nm
  # eq. C6: a stance-hip torque pushes the foot along x; at the foot's lateral offset from the
  # COM that is a yaw moment (braking on the left foot turns left).
  side_st = jp.where(sw_right, 1.0, -1.0)  # +1: the stance foot is the left one
  tau_yaw = -side_st * (cfg.yaw_kp * e_yaw + cfg.yaw_kd * (cmd[2] - yaw_rate))
  tau_st = tau_st.at[1].add(tau_pitch - tau_sw[1] + tau_yaw)
  tau_st = tau_st.at[0].add(tau_roll - tau_sw[0])

  tau = jp.zeros((2, 3), f32)
  tau = tau.at[stance].set(tau_st).at[sw].set(tau_sw).reshape(6)
  # Start-up double support: each leg carries half the vertical force and half the attitude
  # torques (no swing leg, no abduction feed-forward: the two weight moments cancel).
  J_sw = foot_jacobian_body(q_sw, sw)
  tau_pitch_ds = 0.5 * (cfg.pitch_kp * (pitch - cfg.pitch_des_rad) + cfg.pitch_kd * omega_h[1])
  tau_roll_ds = 0.5 * (cfg.roll_kp * roll + cfg.roll_kd * omega_h[0])

  def ds_leg(J):
    return (J.T @ (0.5 * f_foot_b)) * jp.array([0.0, 0.0, 1.0]) + jp.stack([tau_roll_ds, tau_pitch_ds, 0.0])

  tau_ds = jp.zeros((2, 3), f32).at[stance].set(ds_leg(J_st)).at[sw].set(ds_leg(J_sw)).reshape(6)
  tau = jp.where(standing, tau_ds, tau)
  tau = jp.clip(tau, -cfg.torque_limit_nm, cfg.torque_limit_nm)

  update = t >= cs.t_next_control_s - 1e-6
  tau = jp.where(update, tau, cs.tau_hold)
  new = ControllerState(
    stance=stance.astype(jp.int32),
    t_touchdown_s=t_td,
    swing_start_h=swing_start,
    cmd_filt=cmd,
    vel_filt_h=vel_h,
    tau_hold=tau,
    t_next_control_s=jp.where(update, t + cfg.control_dt_s, cs.t_next_control_s),
    t_last_s=t,
    steps=cs.steps + swap.astype(jp.int32),
    place_offset=off,
    yaw_des_rad=yaw_des,
    yaw_rate_filt=yaw_rate,
    yaw_filt_rad=yaw_f,
  )
  # Between control updates nothing changes but the torque hold (zero-order hold).
  new = jax.tree.map(lambda n, o: jp.where(update, n, o), new, cs)
  info = dict(
    phase=phase,
    stance=stance,
    height_m=height,
    pitch_rad=pitch,
    roll_rad=roll,
    yaw_rad=yaw,
    vel_h=vel_h,
    cmd_filt=cmd,
    foot_target_h=p_sw_des_h,
    swing_foot_h=p_sw_h,
    stance_foot_h=p_st_h,
    u=u,
    v_pre=v_pre,
    q_swing_des=q_sw_des,
    place_offset=off,
  )
  return tau, new, info
