"""Initial-state distributions: the report's Table 3, Table 1 and §2.4.3.

A start is ``center + U(-half, half) + N(0, std)`` over the state vector
``(x, θ1[, θ2], ẋ, θ̇1[, θ̇2])`` (Table 3's column order, positions then
velocities; θ2 relative to θ1). Angles: 0 = upright, -π = hanging.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Tuple

import jax
import jax.numpy as jnp

PI = math.pi


@dataclasses.dataclass(frozen=True)
class InitSpec:
  center: Tuple[float, ...]
  half: Tuple[float, ...]  # uniform half-widths
  std: Tuple[float, ...]  # Gaussian standard deviations
  doc: str

  def sample(self, key: jax.Array) -> jax.Array:
    """One start, shape ``(2 * n_joints,)``, float32."""
    ku, kn = jax.random.split(key)
    c = jnp.asarray(self.center, jnp.float32)
    h = jnp.asarray(self.half, jnp.float32)
    s = jnp.asarray(self.std, jnp.float32)
    u = jax.random.uniform(ku, c.shape, jnp.float32, -1.0, 1.0)
    n = jax.random.normal(kn, c.shape, jnp.float32)
    return c + h * u + s * n

  def max_abs_theta1(self) -> float:
    """Largest |θ1 - center| a start can have (for the balance end rule)."""
    return float(self.half[1]) + 4.0 * float(self.std[1])


def _spec(center, half=None, std=None, doc=""):
  n = len(center)
  return InitSpec(
      tuple(float(c) for c in center),
      tuple(float(h) for h in (half or [0.0] * n)),
      tuple(float(s) for s in (std or [0.0] * n)),
      doc,
  )


# Single pole: state (x, θ, ẋ, θ̇).
SINGLE: Dict[str, InitSpec] = {
    "balance_1": _spec([0, 0, 0, 0], [0.1, 0.1, 0.1, 0.1],
                       doc="Table 3 balance level (1): every value U(-0.1, 0.1)."),
    "balance_2": _spec([0, 0, 0, 0], [0.4, 0.2, 0.8, 0.6],
                       doc="Table 3 balance level (2): x±0.4, θ±0.2, ẋ±0.8, θ̇±0.6."),
    "balance_3": _spec([0, 0, 0, 0], [0.6, 0.3, 1.8, 1.8],
                       doc="Table 3 balance level (3): x±0.6, θ±0.3, ẋ±1.8, θ̇±1.8."),
    "swingup": _spec([0, -PI, 0, 0],
                     doc="Table 3 swing-up: hanging still at x = 0 (deterministic)."),
    "swingup_noise": _spec([0, -PI, 0, 0], [0.5, PI, 2.0, 2.0],
                           doc="Table 1 noise: x U(-0.5,0.5), θ U(-π,π) about hanging "
                               "(so any angle), ẋ U(-2,2), θ̇ U(-2,2)."),
    "thrower": _spec([0, -PI, 0, 0], [0.1, 0.1, 0, 0], [0, 0, 0.1, 0.1],
                     doc="§2.4.3 thrower: U(-0.1,0.1) on x and θ, N(0, 0.1) on the "
                         "velocities, then θ -= π (hanging)."),
    "catcher": _spec([0, 0, 0, 0], [0.5, 0.5, 1.5, 3.0],
                     doc="§2.4.3 catcher: near-upright states with speed, as a thrower "
                         "delivers them. The report gives no ranges; ours: x±0.5, "
                         "θ±0.5, ẋ±1.5, θ̇±3.0."),
}

# Double pole: state (x, θ1, θ2, ẋ, θ̇1, θ̇2).
DOUBLE: Dict[str, InitSpec] = {
    "balance": _spec([0] * 6, [0.1] * 6,
                     doc="Table 3 double balance: every value U(-0.1, 0.1)."),
    "swingup": _spec([0, -PI, 0, 0, 0, 0],
                     doc="Table 3 double swing-up: hanging still (deterministic)."),
    "swingup_noise": _spec([0, -PI, 0, 0, 0, 0], [0, 0.1, 0.1, 0, 0, 0],
                           doc="Hanging, still, θ1 and θ2 each U(-0.1, 0.1)."),
    "thrower": _spec([0, -PI, 0, 0, 0, 0], [0.1, 0.1, 0.1, 0, 0, 0],
                     [0, 0, 0, 0.1, 0.1, 0.1],
                     doc="§2.4.3 thrower, double: U(-0.1,0.1) on positions, "
                         "N(0, 0.1) on velocities, θ1 -= π."),
    "catcher": _spec([0] * 6, [0.3, 0.2, 0.3, 1.0, 1.5, 2.0],
                     doc="§2.4.3 catcher, double (ranges ours): x±0.3, θ1±0.2, "
                         "θ2±0.3, ẋ±1, θ̇1±1.5, θ̇2±2."),
}

# DMC cartpole: state (x, θ, ẋ, θ̇).
DMC: Dict[str, InitSpec] = {
    "dmc": _spec([0, PI, 0, 0], std=[0.01, 0.01, 0.01, 0.01],
                 doc="DMC swing_up: x, θ-π, ẋ, θ̇ each N(0, 0.01)."),
}


# ---- issue 7 (model-free double swing-up): a mixture of start boxes -------
@dataclasses.dataclass(frozen=True)
class MixSpec(InitSpec):
  """A mixture of :class:`InitSpec` boxes: part ``i`` with probability ``weights[i]``.

  ``center``/``half``/``std`` are the bounding box of every part (what
  ``max_abs_theta1`` and the bounds checks read); ``sample`` draws a part,
  then a start from it.
  """

  parts: Tuple[InitSpec, ...] = ()
  weights: Tuple[float, ...] = ()

  def sample(self, key: jax.Array) -> jax.Array:
    kc, kp = jax.random.split(key)
    p = jnp.asarray(self.weights, jnp.float32)
    i = jax.random.choice(kc, len(self.parts), p=p / jnp.sum(p))
    xs = jnp.stack([part.sample(k) for part, k in
                    zip(self.parts, jax.random.split(kp, len(self.parts)))])
    return xs[i]


_DOUBLE_BROAD = _spec([0, -PI, 0, 0, 0, 0], [0.5, PI, PI, 1.0, 2.0, 2.0],
                      doc="Double, broad: x U(-0.5,0.5), θ1 U(-π,π) about hanging (any "
                          "angle), θ2 U(-π,π), ẋ U(-1,1), θ̇1, θ̇2 U(-2,2).")
DOUBLE["swingup_broad"] = _DOUBLE_BROAD
DOUBLE["swingup_mix"] = MixSpec(
    _DOUBLE_BROAD.center, _DOUBLE_BROAD.half, _DOUBLE_BROAD.std,
    doc="Half §2.4.3 thrower starts (hanging), half 'swingup_broad' (any angles, "
        "moving): the broad half puts the learner near upright from the first "
        "update, the hanging half is the test's start.",
    parts=(DOUBLE["thrower"], _DOUBLE_BROAD), weights=(0.5, 0.5))

DOUBLE["handover"] = _spec([0] * 6, [0.3, 0.2, 0.2, 0.5, 1.5, 1.5],
                           doc="Double, the default throw-catch hand-over region as a start box "
                               "(|θ1|, |θ2| < 0.2 rad, |θ̇1|, |θ̇2| < 1.5 rad/s) with x±0.3, ẋ±0.5: "
                               "to measure what a catcher holds of it.")

def _bounding(*parts: InitSpec):
  """(center, half) of the box holding every part's uniform box (Gaussian parts: ±4 std)."""
  lo = [min(p.center[i] - p.half[i] - 4 * p.std[i] for p in parts) for i in range(len(parts[0].center))]
  hi = [max(p.center[i] + p.half[i] + 4 * p.std[i] for p in parts) for i in range(len(parts[0].center))]
  return (tuple((a + b) / 2 for a, b in zip(lo, hi)), tuple((b - a) / 2 for a, b in zip(lo, hi)))


DOUBLE["swingup_mix3"] = MixSpec(
    *_bounding(_DOUBLE_BROAD, DOUBLE["catcher"]), _DOUBLE_BROAD.std,
    doc="0.4 §2.4.3 thrower (hanging), 0.4 'swingup_broad', 0.2 §2.4.3 'catcher' "
        "(near upright, moving). Measured with 'swingup_mix' (PPO, 6 M steps): the "
        "learner never held a near-upright start, which the broad box draws with "
        "p < 1 %; the catcher part trains the hold from the start.",
    parts=(DOUBLE["thrower"], _DOUBLE_BROAD, DOUBLE["catcher"]), weights=(0.4, 0.4, 0.2))
