"""The cart-poles' physical facts, one home each: angle wrap, link geometry, tip height, link energy.

Everything here is read from the MJCF (:meth:`PoleGeometry.from_model`), never typed as numbers, and
works on NumPy and JAX arrays alike: the JAX path is what the envs and rewards jit, the NumPy path
what the start banks' native-MuJoCo simulation and the evaluators' float64 oracles call per state.
This module imports nothing else of ``mjx_envs``, so every other module of the package can import it.

Conventions: angles in rad, 0 = upright, θ2 relative to link 1 (so θ1 + θ2 is link 2's absolute
angle); heights above the cart's hinge, metres; ``qpos = (x, θ1[, θ2])`` along the last axis.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from toolkit.rotations import wrap_angle

__all__ = ["PoleGeometry", "link_energy", "link_energy_of_state", "tip_height", "wrap_angle"]


def _xp(*values):
  """``jnp`` if any value is a JAX array (or tracer), else ``numpy``."""
  return jnp if any(isinstance(v, jax.Array) for v in values) else np


@dataclasses.dataclass(frozen=True)
class PoleGeometry:
  """A cart-pole's links as its MJCF defines them (build with :meth:`from_model`).

  The inertial fields are link 1's; a double pole's two links must be identical (checked), which
  :func:`link_energy` relies on.
  """

  n_links: int
  """1 (single, DMC) or 2 (double)."""
  l1_m: float
  """Link 1's length: hinge to link 2's hinge (double) or to the tip (single), metres."""
  l2_m: float
  """Link 2's length, its hinge to the tip, metres (0 for a single pole)."""
  link_mass_kg: float
  """Mass of one link, kg."""
  link_com_m: float
  """Distance from a link's hinge to its centre of mass, metres."""
  link_inertia_kgm2: float
  """A link's moment of inertia about its centre of mass, around the hinge axis, kg·m²."""
  gravity_mps2: float
  """Magnitude of the model's gravity, m/s²."""
  hinge_height_m: float
  """Height of link 1's hinge above the world origin (what the tip height is measured from), metres."""

  @property
  def max_tip_m(self) -> float:
    """Tip height with every link upright, metres (the most :func:`tip_height` can be)."""
    return self.l1_m + self.l2_m

  @property
  def upright_energy_j(self) -> float:
    """:func:`link_energy` of a double pole's links upright and still, J."""
    return self.link_mass_kg * self.gravity_mps2 * (self.link_com_m + self.l1_m + self.link_com_m)

  @classmethod
  def from_model(cls, m: mujoco.MjModel) -> PoleGeometry:
    """Read the links off a cart-pole model: the bodies of its hinge joints, in tree order, and
    the site ``tip`` on the last one. Raises ValueError if the model is not such a cart-pole."""
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    links = [int(m.jnt_bodyid[j]) for j in hinges]
    if len(links) not in (1, 2):
      raise ValueError(f"cart-pole model: expected 1 or 2 hinge joints (links), found {len(links)}")
    try:
      tip = m.site("tip")
    except KeyError:
      raise ValueError("cart-pole model: expected a site named 'tip' at the end of the last link") from None
    if int(tip.bodyid[0]) != links[-1]:
      raise ValueError("cart-pole model: the site 'tip' must be on the last link")
    inertial = [_link_inertial(m, b, j) for b, j in zip(links, hinges)]
    if len(links) == 2 and not np.allclose(inertial[0], inertial[1], rtol=1e-12, atol=0.0):
      raise ValueError(f"double cart-pole: the two links differ (mass, com, inertia {inertial}); expected equal links")
    cart = int(m.body_parentid[links[0]])
    if len(links) == 2:
      l1, l2 = float(m.body_pos[links[1], 2]), float(tip.pos[2])
    else:
      l1, l2 = float(tip.pos[2]), 0.0
    mass, com, inertia = inertial[0]
    return cls(
      n_links=len(links),
      l1_m=l1,
      l2_m=l2,
      link_mass_kg=mass,
      link_com_m=com,
      link_inertia_kgm2=inertia,
      gravity_mps2=float(np.linalg.norm(m.opt.gravity)),
      hinge_height_m=float(m.body_pos[cart, 2] + m.body_pos[links[0], 2]),
    )


def _link_inertial(m: mujoco.MjModel, body: int, joint: int) -> tuple[float, float, float]:
  """(mass kg, centre of mass along the link from its hinge m, inertia about the centre around the hinge axis kg·m²)."""
  rot = np.zeros(9)
  mujoco.mju_quat2Mat(rot, m.body_iquat[body])
  rot = rot.reshape(3, 3)
  inertia_body = rot @ np.diag(m.body_inertia[body]) @ rot.T  # principal frame -> body frame
  axis = m.jnt_axis[joint] / np.linalg.norm(m.jnt_axis[joint])
  return float(m.body_mass[body]), float(m.body_ipos[body, 2]), float(axis @ inertia_body @ axis)


def tip_height(qpos, geom: PoleGeometry):
  """Height of the pole tip above the cart's hinge, metres (``y`` of Table 2), from ``qpos (..., nq)``:
  ``l1 cos θ1`` (single) or ``l1 cos θ1 + l2 cos(θ1 + θ2)`` (double). NumPy or JAX."""
  xp = _xp(qpos)
  th1 = qpos[..., 1]
  y = geom.l1_m * xp.cos(th1)
  if geom.n_links == 2:
    y = y + geom.l2_m * xp.cos(th1 + qpos[..., 2])
  return y


def link_energy(geom: PoleGeometry, theta1, theta2, w1, phi):
  """Mechanical energy of a double pole's two links in the cart's frame, J (0 = at hinge height).

  From θ1, θ2 (rad) and the links' absolute angular speeds ``w1 = θ̇1``, ``phi = θ̇1 + θ̇2``
  (rad/s); any shape, NumPy or JAX (the start banks' simulation calls it per state in NumPy,
  where a jitted call would cost more than the physics step).
  """
  xp = _xp(theta1, theta2, w1, phi)
  mass, com, inertia, length = geom.link_mass_kg, geom.link_com_m, geom.link_inertia_kgm2, geom.l1_m
  ke1 = 0.5 * (inertia + mass * com**2) * w1**2
  v2sq = length**2 * w1**2 + com**2 * phi**2 + 2 * length * com * w1 * phi * xp.cos(theta2)
  ke2 = 0.5 * mass * v2sq + 0.5 * inertia * phi**2
  pe = mass * geom.gravity_mps2 * ((com + length) * xp.cos(theta1) + com * xp.cos(theta1 + theta2))
  return ke1 + ke2 + pe


def link_energy_of_state(geom: PoleGeometry, qpos, qvel):
  """:func:`link_energy` of ``qpos = (x, θ1, θ2)``, ``qvel = (ẋ, θ̇1, θ̇2)`` along the last axis (NumPy or JAX)."""
  return link_energy(geom, qpos[..., 1], qpos[..., 2], qvel[..., 1], qvel[..., 1] + qvel[..., 2])
