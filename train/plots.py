"""Reward curve of a run: eval reward against env steps and against wall time."""

from __future__ import annotations

import os


def reward_curve(rows: list[dict], path: str, title: str) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  steps = [r["step"] for r in rows]
  wall = [r["wall_s"] for r in rows]
  rew = [r["eval_reward"] for r in rows]
  std = [r.get("eval_reward_std", 0.0) or 0.0 for r in rows]
  fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
  for a, x, lab in ((ax[0], steps, "env steps"), (ax[1], wall, "wall time [s]")):
    a.plot(x, rew, marker="o", ms=3)
    lo = [m - s for m, s in zip(rew, std)]
    hi = [m + s for m, s in zip(rew, std)]
    a.fill_between(x, lo, hi, alpha=0.2)
    a.set_xlabel(lab)
    a.set_ylabel("eval episode reward")
    a.grid(alpha=0.3)
  fig.suptitle(title)
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=110)
  plt.close(fig)
  os.replace(tmp, path)
