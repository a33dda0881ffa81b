"""Every command in the README runs as a user types it, from a project-like folder with the default
relative output folders (``runs/``, ``data/``), on tiny settings appended to the typed flags.

The README is the stable surface: this file reads its ``bash`` blocks, so a command added there
without tiny settings here fails :func:`test_every_readme_command_has_tiny_settings`. Commands run
in-process (``runpy``, with ``sys.argv`` and the working folder set as the shell would) so that
the compiled programs are shared between them; ``<stamp>`` stands for the run folder that an
earlier command of the same family wrote.

Running every command takes about 20 minutes on 2 cores (one training compile each), more than the
suite's budget, so it is opt-in: ``README_COMMANDS=1 python -m pytest -q tests/test_readme_commands.py``
(before a release, and whenever a command line or a config changes). The check that every README
command has tiny settings runs always.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import runpy
import shlex
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(REPO, "README.md")
SHARED = os.path.normpath(os.path.join(REPO, "..", "shared"))

# Settings small enough to compile and run in seconds; appended after the README's own flags
# (argparse keeps the last value), so every typed flag is still parsed and validated.
_PPO = (
  "--num-timesteps 64 --num-envs 8 --batch-size 8 --num-minibatches 1 --unroll-length 4 --num-evals 2 "
  "--num-eval-envs 4 --eval-episodes 4 --episode-seconds 1 --eval-seconds 6 --policy-hidden 8 --value-hidden 8 "
  "--video false"
)
_OFFPOLICY = (
  "--num-timesteps 64 --num-envs 8 --batch-size 8 --min-replay-size 16 --max-replay-size 256 --num-evals 2 "
  "--num-eval-envs 4 --eval-episodes 4 --episode-seconds 1 --eval-seconds 6 --hidden 8,8 --video false"
)
TINY: dict[str, str] = {
  "python -m train.ppo": _PPO,
  "python -m train.sac": _OFFPOLICY,
  "python -m train.dqn": _OFFPOLICY,
  "python -m train.ddpg": _OFFPOLICY,
  "python -m train.a2c": (
    "--num-timesteps 64 --num-envs 8 --unroll-length 4 --num-evals 2 --num-eval-envs 4 --eval-episodes 4 "
    "--episode-seconds 1 --eval-seconds 6 --policy-hidden 8 --value-hidden 8 --video false"
  ),
  "python -m train.curriculum": _PPO + " --level-steps 64",
  "python -m train.throw_catch": _PPO
  + " --catcher-steps-per-level 64 --hold-episodes 2 --hold-seconds 6 --hold-min-s 1",
  "python -m train.evaluate": "--episodes 4 --seconds 6 --no-videos",
  "python -m train.export": "",
  "python -m train.cem_swingup": (
    "--ff-population 4 --ff-elite 2 --ff-iterations 1 --ff-restarts 1 --ff-episode-seconds 1 --ff-min-upright-s 0.1 "
    "--feedback-population 4 --feedback-elite 2 --feedback-starts 2 --noise-schedule 0.1 --feedback-iterations 1 "
    "--feedback-std 0.4 "
    "--feedback-episode-seconds 2 --eval-episodes 2 --eval-seconds 6 --hold-seconds 1 --video false"
  ),
  "python -m train.pilco": (
    "--random-samples 256 --model-hidden 8,8 --model-iterations 2 --model-refit-iterations 2 --ensemble-size 1 "
    "--traj-restarts 2 --traj-iterations 2 --traj-reopt-iterations 2 --iterations 1 --trial-seconds 1 "
    "--eval-episodes 2 --eval-seconds 6 --hold-seconds 1 --upper-bound false --video false"
  ),
  "python -m mjx_envs.biped.walk_eval": "--episodes 2 --seconds 0.2 --settle-s 0.05 --video false --out runs/walk",
  "python -m mjx_envs.biped.record": "--episodes 2 --seconds 0.2",
  "python -m estimator.data check": "",
  "python -m estimator.data import-csv": "",
  "python -m estimator.importers csv": "",
  "python -m estimator.replay": "--max-steps 200 --no-plots",
  "python -m estimator.tune": "--steps 2 --max-steps 200",
  "python -m estimator.closed_loop": "--episodes-per-setting 1 --seconds 0.2 --noise-scales 1 --presets report",
  "python -m estimator.kinematics": "",
  "python bench/ekf_throughput.py": "--batch 2 --seconds 0.2 --numpy-steps 50 --sweep 16",
  "python bench/algorithms.py": "--help",
  "python -m train.reproduce": "--help",
}
# Commands whose README form needs a file the user brings: the test makes a stand-in first.
NOT_RUN = {
  "python3 -m venv",  # the two set-up commands: .ci/run does exactly these on a fresh clone
  "python -m pytest",
}


def readme_commands() -> list[str]:
  text = open(README).read()
  out = []
  for block in re.findall(r"```bash\n(.*?)```", text, re.S):
    cmd = ""
    for line in block.splitlines():
      line = re.split(r"\s+#\s", line)[0].rstrip()
      if line.endswith("\\"):
        cmd += line[:-1] + " "
        continue
      cmd = (cmd + line).strip()
      if cmd:
        out.append(" ".join(cmd.split()))
      cmd = ""
  return out


def _family(cmd: str) -> str | None:
  best = None
  for prefix in list(TINY) + sorted(NOT_RUN):
    if (cmd == prefix or cmd.startswith(prefix + " ")) and (best is None or len(prefix) > len(best)):
      best = prefix
  return best


def test_every_readme_command_has_tiny_settings():
  missing = [c for c in readme_commands() if _family(c) is None]
  assert not missing, "add tiny settings for these README commands to TINY:\n" + "\n".join(missing)
  assert len(readme_commands()) > 20


@contextlib.contextmanager
def _as_typed(argv: list[str], cwd: str):
  old_argv, old_cwd = sys.argv, os.getcwd()
  sys.argv = argv
  os.chdir(cwd)
  try:
    yield
  finally:
    sys.argv = old_argv
    os.chdir(old_cwd)


def _run(cmd: str, cwd: str) -> int:
  """Run one ``python -m MOD ...`` / ``python SCRIPT ...`` command in this process; its exit code."""
  argv = shlex.split(cmd)
  assert argv[0] == "python", cmd
  with _as_typed(argv[1:], cwd):
    try:
      if argv[1] == "-m":
        sys.argv = [argv[2], *argv[3:]]
        runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
      else:
        sys.argv = argv[1:]
        runpy.run_path(os.path.join(REPO, argv[1]), run_name="__main__")
    except SystemExit as e:
      return 0 if e.code is None else int(e.code) if isinstance(e.code, int) else 1
  return 0


def _resolve(cmd: str, cwd: str) -> str:
  """Fill the README's placeholders the way a user would: the newest matching run folder, a real file."""

  def newest(pattern: str) -> str:
    hits = sorted(glob.glob(os.path.join(cwd, pattern)), key=os.path.getmtime)
    assert hits, f"{cmd}: no {pattern} yet (the command that writes it runs earlier)"
    return os.path.relpath(hits[-1], cwd)

  cmd = re.sub(r"runs/([\w]+)-([\w]+)-<stamp>", lambda m: newest(f"runs/{m.group(1)}-{m.group(2)}-*"), cmd)
  cmd = cmd.replace("DATA.h5", "examples/biped_small.h5")
  return cmd.replace("../shared/", SHARED + "/")


@pytest.fixture(scope="module")
def project_dir(tmp_path_factory):
  """A folder laid out like the project root for a user: examples/ beside the default runs/, data/."""
  d = tmp_path_factory.mktemp("user")
  os.symlink(os.path.join(REPO, "examples"), os.path.join(d, "examples"))
  os.symlink(os.path.join(REPO, "bench"), os.path.join(d, "bench"))
  return str(d)


def _commands_in_order() -> list[str]:
  return [c for c in readme_commands() if _family(c) not in NOT_RUN]


def _write_biped_csvs(folder: str, steps: int = 300) -> None:
  """CSV logs in :data:`estimator.data.CSV_COLUMNS` (the biped's fixed layout), one per trajectory."""
  import numpy as np

  from estimator import data as D

  b = D.load(os.path.join(REPO, "examples", "biped_small.h5"), max_steps=steps)
  os.makedirs(folder, exist_ok=True)
  for i in range(min(2, len(b.names))):
    n = int(min(b.lengths[i], steps))
    parts = [b.t[i, :n, None], b.imu_quat[i, :n], b.gyro[i, :n], b.acc[i, :n], b.q[i, :n], b.qd[i, :n]]
    parts += [b.contact[i, :n], b.contact_force[i, :n]]
    rows = np.concatenate([np.asarray(p, np.float64).reshape(n, -1) for p in parts], axis=1)
    assert rows.shape[1] == len(D.CSV_COLUMNS)
    path = os.path.join(folder, f"walk{i:02d}.csv")
    np.savetxt(path, rows, delimiter=",", header=",".join(D.CSV_COLUMNS), comments="")


@pytest.mark.skipif(
  os.environ.get("README_COMMANDS") != "1", reason="opt-in (about 20 min, serially): README_COMMANDS=1"
)
@pytest.mark.parametrize("cmd", _commands_in_order())
def test_readme_command_runs_as_typed(cmd, project_dir):
  # Later commands read the run folders and data earlier ones write, in README order: one process.
  assert "PYTEST_XDIST_WORKER" not in os.environ, (
    "run these serially: README_COMMANDS=1 python -m pytest -q tests/test_readme_commands.py (no -n)"
  )
  if cmd.startswith("python -m estimator.data import-csv"):
    # The README's `logs/*.csv` are a user's own logs: two short ones cut from the example dataset stand in.
    _write_biped_csvs(os.path.join(project_dir, "logs"))
  if "go1" in cmd and not os.path.isdir(os.path.join(SHARED, "realdata", "go1")):
    pytest.skip(f"the Go1 log is not at {SHARED}/realdata/go1")
  if cmd.startswith("python -m estimator.data check data/"):
    assert glob.glob(os.path.join(project_dir, "data", "*.h5")), "record runs before check"
  full = _resolve(cmd, project_dir)
  if "logs/*.csv" in full:
    full = full.replace("logs/*.csv", " ".join(sorted(glob.glob("logs/*.csv", root_dir=project_dir))))
  full += " " + TINY[_family(cmd)]
  assert _run(full, project_dir) == 0, full
