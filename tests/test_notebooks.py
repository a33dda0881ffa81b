"""The notebooks run top to bottom headless (QUICK=1 settings) and are committed without outputs."""

import json
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NB_DIR = os.path.join(REPO, "notebooks")
NOTEBOOKS = ("01_cartpole_rl.ipynb", "02_biped_ekf.ipynb", "03_pilco_double_pendulum.ipynb")
# The budget per notebook, enforced per cell (nbclient). NOTEBOOK_TIMEOUT_S raises it on a
# machine shared with other jobs (the default is the budget; CI runs the default).
TIMEOUT_S = int(os.environ.get("NOTEBOOK_TIMEOUT_S", "180"))


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_has_no_outputs(name):
  with open(os.path.join(NB_DIR, name)) as fh:
    nb = json.load(fh)
  for i, cell in enumerate(nb["cells"]):
    if cell["cell_type"] == "code":
      assert cell.get("outputs") == [], f"{name} cell {i} has outputs: strip them"
      assert cell.get("execution_count") is None, f"{name} cell {i} has an execution count"


def test_notebooks_are_what_the_builder_writes(tmp_path):
  """notebooks/_build.py is the source: the committed files equal what it writes."""
  import importlib.util

  spec = importlib.util.spec_from_file_location("_nb_build", os.path.join(NB_DIR, "_build.py"))
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  import nbformat

  for name, cells in (
    ("01_cartpole_rl.ipynb", mod.CARTPOLE),
    ("02_biped_ekf.ipynb", mod.BIPED),
    ("03_pilco_double_pendulum.ipynb", mod.PILCO),
  ):
    with open(os.path.join(NB_DIR, name)) as fh:
      committed = fh.read()
    assert json.loads(nbformat.writes(mod.nb(cells))) == json.loads(committed), (
      f"{name}: re-run python notebooks/_build.py"
    )


def _kernel_name() -> str:
  """A kernelspec whose python is this interpreter (installed into sys.prefix if missing)."""
  from jupyter_client.kernelspec import KernelSpecManager

  ksm = KernelSpecManager()
  for name, spec in ksm.get_all_specs().items():
    argv = spec["spec"]["argv"]
    if argv and os.path.realpath(argv[0]) == os.path.realpath(sys.executable):
      return name
  subprocess.run(
    [
      sys.executable,
      "-m",
      "ipykernel",
      "install",
      "--sys-prefix",
      "--name",
      "mjx-pendulum-biped",
      "--display-name",
      "mjx-pendulum-biped",
    ],
    check=True,
    capture_output=True,
  )
  return "mjx-pendulum-biped"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_headless(name, tmp_path, monkeypatch):
  nbformat = pytest.importorskip("nbformat")
  nbclient = pytest.importorskip("nbclient")
  pytest.importorskip("ipykernel")
  monkeypatch.setenv("QUICK", "1")
  monkeypatch.setenv("MPLBACKEND", "Agg")
  with open(os.path.join(NB_DIR, name)) as fh:
    nb = nbformat.read(fh, as_version=4)
  client = nbclient.NotebookClient(
    nb, timeout=TIMEOUT_S, kernel_name=_kernel_name(), resources={"metadata": {"path": NB_DIR}}
  )
  import time

  t0 = time.perf_counter()
  client.execute()  # raises CellExecutionError on the first failing cell
  wall = time.perf_counter() - t0
  errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
  assert not errors, errors
  # the plots were drawn: every notebook shows at least two figures
  images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
  assert len(images) >= 2, f"{name}: {len(images)} figures"
  print(f"{name}: {wall:.0f} s")
