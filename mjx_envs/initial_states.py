"""Initial-state distributions: the report's Table 3, Table 1 and §2.4.3.

A start is ``center + U(-half, half) + N(0, std)`` over the state vector
``(x, θ1[, θ2], ẋ, θ̇1[, θ̇2])`` (Table 3's column order, positions then
velocities; θ2 relative to θ1). Angles: 0 = upright, -π = hanging.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_envs import assets
from mjx_envs import geometry as geo

PI = math.pi


@dataclasses.dataclass(frozen=True)
class InitSpec:
  center: tuple[float, ...]
  half: tuple[float, ...]  # uniform half-widths
  std: tuple[float, ...]  # Gaussian standard deviations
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


@dataclasses.dataclass(frozen=True)
class MixSpec(InitSpec):
  """A mixture of :class:`InitSpec` boxes: part ``i`` with probability ``weights[i]``.

  ``center``/``half``/``std`` are the bounding box of every part (what
  ``max_abs_theta1`` and the bounds checks read); ``sample`` draws a part,
  then a start from it.
  """

  parts: tuple[InitSpec, ...] = ()
  weights: tuple[float, ...] = ()

  def sample(self, key: jax.Array) -> jax.Array:
    kc, kp = jax.random.split(key)
    p = jnp.asarray(self.weights, jnp.float32)
    i = jax.random.choice(kc, len(self.parts), p=p / jnp.sum(p))
    xs = jnp.stack([part.sample(k) for part, k in zip(self.parts, jax.random.split(kp, len(self.parts)))])
    return xs[i]


def _bounding(*parts: InitSpec):
  """(center, half) of the box holding every part's uniform box (Gaussian parts: ±4 std)."""
  lo = [min(p.center[i] - p.half[i] - 4 * p.std[i] for p in parts) for i in range(len(parts[0].center))]
  hi = [max(p.center[i] + p.half[i] + 4 * p.std[i] for p in parts) for i in range(len(parts[0].center))]
  return (tuple((a + b) / 2 for a, b in zip(lo, hi)), tuple((b - a) / 2 for a, b in zip(lo, hi)))


# ---- a reverse curriculum from time-reversed falls ----
_FALL_BANKS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # (states, tip heights)
_FILTERED_BANKS: dict[tuple, np.ndarray] = {}


@dataclasses.dataclass(frozen=True)
class ReversedFallSpec(InitSpec):
  """Starts on the way *up*: states of passive falls from upright, velocities reversed.

  Why: without friction the unforced cart-pole's equations are
  time-reversible, so if a fall from near upright passes state ``(q, v)``
  after ``t`` seconds, the exact motion from ``(q, -v)`` returns to near
  upright in ``t`` seconds with the motor off. Drawing starts from such states
  over ``t`` in ``[0, seconds]`` is a reverse curriculum (Florensa et al.
  2017, "Reverse curriculum generation"): short ``t`` are balance starts, long
  ``t`` are swing-up states at the upright energy. The coast itself does not
  get there: the upright is unstable, so the reversal's small errors (joint
  damping 0.05 N·m·s/rad, the Euler step, the perturbation) grow like
  ``exp(λ t)`` on the way up (a coast from 0.5 s back ends well short of the
  top, one from 1 s back below the hinge). So these are starts from which the upright is
  *reachable with feedback*, the more so the smaller ``t``: the correction is
  what the learner has to learn. Hanging starts are not in the bank: mix it
  with them (``MixSpec``).

  The bank is simulated once per process in native MuJoCo (the double
  cart-pole's MJCF, 10 ms Euler steps, the slider limit on, no force):
  ``n_falls`` falls from upright with ``θ1, θ2 ~ U(-perturb_rad, perturb_rad)``
  and still, recorded every ``record_every`` physics steps, a fall's record
  cut where the cart comes within 0.1 m of the rail (the stop would break
  reversibility). Seeded, so the same for every process.
  ``center``/``half``/``std`` are the bank's bounding box.
  """

  seconds: float = 3.0
  n_falls: int = 512
  perturb_rad: float = 0.05
  record_every: int = 5
  bank_seed: int = 0
  min_tip_m: float | None = None
  """Keep only states whose tip is at least this high above the hinge, m (None: all)."""
  max_abs_x_m: float | None = None
  """Keep only states with the cart within this distance of the rail's centre, m (None: all)."""
  drain_gain: float = 0.0
  """> 0: the fall is *driven*: ``u = clip(drain_gain p - 0.5 x - 0.3 ẋ, -1, 1)`` with ``p``
  the links' horizontal momentum relative to the cart, kg·m/s (see :func:`simulate_falls`)."""
  stop_energy_j: float | None = None
  """End a fall's record once the links' energy (cart frame) is below this, J (None: run ``seconds``)."""
  energy_bin_j: float | None = None
  """Thin the bank to (about) the same number of states in every energy bin this wide, J:
  a drained fall spends most of its time near hanging (None: keep every state)."""

  def bank(self):
    """The bank, ``(N, 6)`` float32 numpy array of starts ``(x, θ1, θ2, ẋ, θ̇1, θ̇2)``."""
    key = (
      self.seconds,
      self.n_falls,
      self.perturb_rad,
      self.record_every,
      self.bank_seed,
      self.drain_gain,
      self.stop_energy_j,
    )
    if key not in _FALL_BANKS:
      _FALL_BANKS[key] = simulate_falls(*key)
    fkey = key + (self.min_tip_m, self.max_abs_x_m, self.energy_bin_j)
    if fkey in _FILTERED_BANKS:
      return _FILTERED_BANKS[fkey]
    rows, tip = _FALL_BANKS[key]
    keep = np.ones(len(rows), bool)
    if self.energy_bin_j is not None:
      e = geo.link_energy_of_state(_DOUBLE_GEOMETRY, rows[:, :3], rows[:, 3:])
      b = np.floor((e - e.min()) / self.energy_bin_j).astype(int)
      cap = int(np.median(np.bincount(b)[np.bincount(b) > 0]))
      # each state's rank among its bin's states in a seeded shuffle; keep the first `cap`
      order = np.random.default_rng(self.bank_seed).permutation(len(rows))
      order = order[np.argsort(b[order], kind="stable")]  # grouped by bin, shuffled within
      starts = np.searchsorted(b[order], b[order], side="left")
      rank = np.empty(len(rows), int)
      rank[order] = np.arange(len(rows)) - starts
      keep &= rank < cap
    if self.min_tip_m is not None:
      keep &= tip >= self.min_tip_m
    if self.max_abs_x_m is not None:
      keep &= np.abs(rows[:, 0]) <= self.max_abs_x_m
    if not keep.any():
      raise ValueError(f"ReversedFallSpec: no state passes min_tip_m={self.min_tip_m}, max_abs_x_m={self.max_abs_x_m}")
    _FILTERED_BANKS[fkey] = rows[keep]
    return _FILTERED_BANKS[fkey]

  def sample(self, key: jax.Array) -> jax.Array:
    b = jnp.asarray(self.bank())
    return b[jax.random.randint(key, (), 0, b.shape[0])]


# The double cart-pole as the falls are simulated: 10 ms Euler steps, the slider's joint limit on
# (CG, one iteration, as the double swing-up task's default config simulates it), no force.
_FALL_PHYSICS_DT_S = 0.01
_DOUBLE_GEOMETRY = assets.pole_geometry("double_cartpole")


def simulate_falls(seconds, n_falls, perturb_rad, record_every, seed, drain_gain=0.0, stop_energy_j=None):
  """Falls from upright; with ``drain_gain`` > 0 a swing-*down* controller drains the links'
  energy: the cart frame's fictitious force does work ``-ẍ p`` on the links (``p`` their
  horizontal momentum relative to the cart), so accelerating the cart along ``p`` removes
  energy; a weak PD term keeps the cart centred. Time-reversing a driven fall is still a
  motion of the system (the inertial, Coriolis and gravity terms are even in time; only
  the joint damping, 0.05 N·m·s/rad, breaks it), with the force played backwards: the
  reversed record is a swing-*up* path from near hanging to upright, every state of it on
  the way up. With gain 0.02 a fall takes about a minute from upright to within 0.5 J of
  hanging still, the cart within ±0.4 m.

  Returns ``(states (N, 6) float32, tip heights (N,) float32)``."""
  m = assets.load_model("double_cartpole", physics_dt_s=_FALL_PHYSICS_DT_S, end_at_rail=False)
  geom = _DOUBLE_GEOMETRY
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  rail = float(m.jnt_range[0, 1])
  l1 = geom.l1_m
  n_steps = int(round(seconds / m.opt.timestep))
  mass, lc = geom.link_mass_kg, geom.link_com_m
  rows, tips = [], []
  for _ in range(n_falls):
    mujoco.mj_resetData(m, d)
    d.qpos[1:3] = rng.uniform(-perturb_rad, perturb_rad, 2)
    d.ctrl[:] = 0.0
    for t in range(0, n_steps + 1, record_every):  # a record, then the physics steps up to the next
      if abs(d.qpos[0]) > rail - 0.1:
        break
      if stop_energy_j is not None and geo.link_energy_of_state(geom, d.qpos, d.qvel) < stop_energy_j:
        break
      if drain_gain > 0:
        q, v = d.qpos, d.qvel
        p = mass * ((lc + l1) * np.cos(q[1]) * v[1] + lc * np.cos(q[1] + q[2]) * (v[1] + v[2]))
        d.ctrl[0] = np.clip(drain_gain * p - 0.5 * q[0] - 0.3 * v[0], -1.0, 1.0)
      th = geo.wrap_angle(d.qpos[1:3])
      rows.append([d.qpos[0], th[0], th[1], -d.qvel[0], -d.qvel[1], -d.qvel[2]])
      tips.append(geo.tip_height(d.qpos, geom))
      mujoco.mj_step(m, d, nstep=min(record_every, n_steps + 1 - t))
  return np.asarray(rows, np.float32), np.asarray(tips, np.float32)


# ---- starts recorded elsewhere: a bank in a .npy file ----------------------
FILE_PREFIX = "file:"
_FILE_BANKS: dict[str, np.ndarray] = {}


@dataclasses.dataclass(frozen=True)
class FileBankSpec(InitSpec):
  """Starts drawn uniformly from the rows of a ``.npy`` array ``(N, 2 * n_joints)``
  (the state order of this module: positions, then velocities; angles in rad,
  0 = upright). Name it ``init="file:PATH"``. Why: to train a policy on states
  another policy reaches (e.g. a catcher on what a thrower delivers at the top,
  ``python -m train.throw_catch arrivals``), a data-driven start distribution.
  ``center``/``half`` are the rows' bounding box."""

  path: str = ""

  def bank(self) -> np.ndarray:
    return _FILE_BANKS[self.path]

  def sample(self, key: jax.Array) -> jax.Array:
    b = jnp.asarray(self.bank())
    return b[jax.random.randint(key, (), 0, b.shape[0])]


def lookup(table: dict[str, InitSpec], name: str, n_state: int) -> InitSpec:
  """The spec named ``name`` in ``table``, or a :class:`FileBankSpec` for ``file:PATH``.

  Raises ValueError naming ``init`` for an unknown name or a bad file.
  """
  if not name.startswith(FILE_PREFIX):
    if name not in table:
      raise KeyError(name)
    return table[name]
  path = name[len(FILE_PREFIX) :]
  if path not in _FILE_BANKS:
    try:
      rows = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
      raise ValueError(f"init={name!r}: cannot read {path!r} as a .npy array ({e})") from None
    if rows.ndim != 2 or rows.shape[1] != n_state or rows.shape[0] < 1:
      raise ValueError(
        f"init={name!r}: expected an array of shape (N >= 1, {n_state}) (positions then velocities), got {rows.shape}"
      )
    if not np.all(np.isfinite(rows)):
      raise ValueError(f"init={name!r}: the array has non-finite values")
    _FILE_BANKS[path] = rows.astype(np.float32)
  rows = _FILE_BANKS[path]
  lo, hi = rows.min(0), rows.max(0)
  return FileBankSpec(
    tuple(float(v) for v in (lo + hi) / 2),
    tuple(float(v) for v in (hi - lo) / 2),
    (0.0,) * n_state,
    doc=f"{len(rows)} starts from {path}",
    path=path,
  )


# ---- the registry: every named start distribution, one literal table per pendulum family ----
# Parts that other entries mix are named first.
_THROWER = _spec(
  [0, -PI, 0, 0, 0, 0],
  [0.1, 0.1, 0.1, 0, 0, 0],
  [0, 0, 0, 0.1, 0.1, 0.1],
  doc="§2.4.3 thrower, double: U(-0.1,0.1) on positions, N(0, 0.1) on velocities, θ1 -= π.",
)
_CATCHER = _spec(
  [0] * 6,
  [0.3, 0.2, 0.3, 1.0, 1.5, 2.0],
  doc="§2.4.3 catcher, double (ranges ours): x±0.3, θ1±0.2, θ2±0.3, ẋ±1, θ̇1±1.5, θ̇2±2.",
)
_BALANCE = _spec([0] * 6, [0.1] * 6, doc="Table 3 double balance: every value U(-0.1, 0.1).")
_BROAD = _spec(
  [0, -PI, 0, 0, 0, 0],
  [0.5, PI, PI, 1.0, 2.0, 2.0],
  doc="Double, broad: x U(-0.5,0.5), θ1 U(-π,π) about hanging (any angle), θ2 U(-π,π), ẋ U(-1,1), θ̇1, θ̇2 U(-2,2).",
)
# Every reversed-fall bank's box: the reach of a fall's states (x, θ1, θ2, ẋ, θ̇1, θ̇2).
_FALL_BOX = ((0.0,) * 6, (1.0, PI, PI, 4.0, 20.0, 40.0), (0.0,) * 6)
_REVERSED_FALL = ReversedFallSpec(
  *_FALL_BOX,
  doc="Time-reversed passive falls from upright (0-3 s back): states that coast up "
  "to near upright with the motor off (a reverse curriculum; see ReversedFallSpec).",
)


def _reversed_fall_cut(seconds: float) -> ReversedFallSpec:
  return ReversedFallSpec(
    *_FALL_BOX,
    doc=f"'reversed_fall' cut at {seconds:.0f} s back (the falls' first {seconds:.0f} s): an earlier "
    "stage of the reverse curriculum (train stage by stage with --thrower-init-run).",
    seconds=seconds,
  )


_REVERSED_FALL_1S = _reversed_fall_cut(1.0)
_REVERSED_SWINGDOWN = ReversedFallSpec(
  *_FALL_BOX,
  doc="Time-reversed *driven* falls: a swing-down controller drains the links' energy "
  "from upright to within 0.5 J of hanging still (about 60 s), played backwards: "
  "states on whole swing-up paths from hanging to upright, at every energy between "
  "(a reverse curriculum over the whole task; see simulate_falls), thinned to the "
  "same count in every 2-J energy bin.",
  seconds=90.0,
  n_falls=128,
  drain_gain=0.02,
  stop_energy_j=-48.9,
  energy_bin_j=2.0,
)
_ARRIVAL = ReversedFallSpec(
  (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
  (0.5, 0.8, 1.6, 4.0, 10.0, 20.0),
  (0.0,) * 6,
  doc="The 'reversed_fall' states with the tip at least 1.08 m up (of 1.2) and the cart "
  "within 0.5 m of the centre: poles arriving at the top with the upright energy, "
  "what a catcher must take over from a thrower.",
  min_tip_m=1.08,
  max_abs_x_m=0.5,
)


def _mix(doc: str, *weighted: tuple[float, InitSpec]) -> MixSpec:
  """A :class:`MixSpec` of ``(weight, part)`` pairs, its box the parts' bounding box."""
  parts = tuple(p for _, p in weighted)
  return MixSpec(
    *_bounding(*parts),
    (0.0,) * 6,
    doc=doc,
    parts=parts,
    weights=tuple(w for w, _ in weighted),
  )


# Single pole: state (x, θ, ẋ, θ̇).
SINGLE: dict[str, InitSpec] = {
  "balance_1": _spec([0, 0, 0, 0], [0.1, 0.1, 0.1, 0.1], doc="Table 3 balance level (1): every value U(-0.1, 0.1)."),
  "balance_2": _spec([0, 0, 0, 0], [0.4, 0.2, 0.8, 0.6], doc="Table 3 balance level (2): x±0.4, θ±0.2, ẋ±0.8, θ̇±0.6."),
  "balance_3": _spec([0, 0, 0, 0], [0.6, 0.3, 1.8, 1.8], doc="Table 3 balance level (3): x±0.6, θ±0.3, ẋ±1.8, θ̇±1.8."),
  "swingup": _spec([0, -PI, 0, 0], doc="Table 3 swing-up: hanging still at x = 0 (deterministic)."),
  "swingup_noise": _spec(
    [0, -PI, 0, 0],
    [0.5, PI, 2.0, 2.0],
    doc="Table 1 noise: x U(-0.5,0.5), θ U(-π,π) about hanging (so any angle), ẋ U(-2,2), θ̇ U(-2,2).",
  ),
  "thrower": _spec(
    [0, -PI, 0, 0],
    [0.1, 0.1, 0, 0],
    [0, 0, 0.1, 0.1],
    doc="§2.4.3 thrower: U(-0.1,0.1) on x and θ, N(0, 0.1) on the velocities, then θ -= π (hanging).",
  ),
  "catcher": _spec(
    [0, 0, 0, 0],
    [0.5, 0.5, 1.5, 3.0],
    doc="§2.4.3 catcher: near-upright states with speed, as a thrower "
    "delivers them. The report gives no ranges; ours: x±0.5, "
    "θ±0.5, ẋ±1.5, θ̇±3.0.",
  ),
}

# Double pole: state (x, θ1, θ2, ẋ, θ̇1, θ̇2).
DOUBLE: dict[str, InitSpec] = {
  "balance": _BALANCE,
  "swingup": _spec([0, -PI, 0, 0, 0, 0], doc="Table 3 double swing-up: hanging still (deterministic)."),
  "swingup_noise": _spec(
    [0, -PI, 0, 0, 0, 0], [0, 0.1, 0.1, 0, 0, 0], doc="Hanging, still, θ1 and θ2 each U(-0.1, 0.1)."
  ),
  "thrower": _THROWER,
  "catcher": _CATCHER,
  "swingup_broad": _BROAD,
  "swingup_mix": _mix(
    "Half §2.4.3 thrower starts (hanging), half 'swingup_broad' (any angles, "
    "moving): the broad half puts the learner near upright from the first "
    "update, the hanging half is the test's start.",
    (0.5, _THROWER),
    (0.5, _BROAD),
  ),
  "handover": _spec(
    [0] * 6,
    [0.3, 0.2, 0.2, 0.5, 1.5, 1.5],
    doc="Double, the default throw-catch hand-over region as a start box "
    "(|θ1|, |θ2| < 0.2 rad, |θ̇1|, |θ̇2| < 1.5 rad/s) with x±0.3, ẋ±0.5: "
    "to measure what a catcher holds of it.",
  ),
  "swingup_mix3": _mix(
    "0.4 §2.4.3 thrower (hanging), 0.4 'swingup_broad', 0.2 §2.4.3 'catcher' "
    "(near upright, moving). Why the catcher part: trained on 'swingup_mix', the "
    "learner never held a near-upright start, which the broad box draws with "
    "p < 1 %; the catcher part trains the hold from the start.",
    (0.4, _THROWER),
    (0.4, _BROAD),
    (0.2, _CATCHER),
  ),
  "reversed_fall": _REVERSED_FALL,
  "reversed_fall_1s": _REVERSED_FALL_1S,
  "reversed_fall_2s": _reversed_fall_cut(2.0),
  "swingup_reverse_mix": _mix(
    "0.4 §2.4.3 thrower (hanging, the test's start), 0.6 'reversed_fall' (on the way "
    "up at the upright energy: the balance and the approach are trained from the "
    "first update).",
    (0.4, _THROWER),
    (0.6, _REVERSED_FALL),
  ),
  "reversed_swingdown": _REVERSED_SWINGDOWN,
  "swingdown_mix": _mix(
    "0.3 §2.4.3 thrower (hanging, the test's start), 0.5 'reversed_swingdown', 0.2 "
    "'reversed_fall' (the approach to the top, thin in the energy-thinned bank).",
    (0.3, _THROWER),
    (0.5, _REVERSED_SWINGDOWN),
    (0.2, _REVERSED_FALL),
  ),
  "reverse_curriculum_mix": _mix(
    "All stages of the reverse curriculum in one draw: 0.3 'reversed_fall_1s', 0.3 "
    "'reversed_fall', 0.25 'reversed_swingdown', 0.15 §2.4.3 thrower (hanging).",
    (0.3, _REVERSED_FALL_1S),
    (0.3, _REVERSED_FALL),
    (0.25, _REVERSED_SWINGDOWN),
    (0.15, _THROWER),
  ),
  "arrival": _ARRIVAL,
  "catch_mix": _mix(
    "0.7 'arrival' (poles coasting up into the top), 0.3 Table 3 double balance.",
    (0.7, _ARRIVAL),
    (0.3, _BALANCE),
  ),
}

# DMC cartpole: state (x, θ, ẋ, θ̇).
DMC: dict[str, InitSpec] = {
  "dmc": _spec([0, PI, 0, 0], std=[0.01, 0.01, 0.01, 0.01], doc="DMC swing_up: x, θ-π, ẋ, θ̇ each N(0, 0.01)."),
}

# pendulum family (``CartPoleConfig.family()``) -> its starts
BY_FAMILY: dict[str, dict[str, InitSpec]] = {"single": SINGLE, "double": DOUBLE, "dmc": DMC}
