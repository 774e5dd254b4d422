"""The notebook walkthroughs run as tests (shortened settings) so they can never rot.

Each notebook in notebooks/ is executed with nbclient in a fresh kernel of *this* interpreter (a
temporary kernelspec pointing at sys.executable, so it works in any venv, e.g. one made by
scripts/setup.sh, and ignores user-installed kernels), with RISKVIEW_NOTEBOOK_QUICK=1; it must run
without an error and end with a picture (a display_data image/png). The stored notebooks must
carry no outputs or execution counts (outputs belong to a run, not to the repository).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOK_DIR = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL_NAME = "drake-riskview-test"
CELL_TIMEOUT_S = 300  # per cell; the whole QUICK notebook takes seconds to tens of seconds


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """A kernelspec for sys.executable under a private JUPYTER_PATH, and the QUICK flag."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "drake_riskview tests", "language": "python",
    }))
    saved = {k: os.environ.get(k) for k in ("JUPYTER_PATH", "RISKVIEW_NOTEBOOK_QUICK", "MPLBACKEND")}
    os.environ["JUPYTER_PATH"] = os.pathsep.join([str(root)] + ([saved["JUPYTER_PATH"]] if saved["JUPYTER_PATH"] else []))
    os.environ["RISKVIEW_NOTEBOOK_QUICK"] = "1"
    os.environ.pop("MPLBACKEND", None)  # let the kernel pick its inline backend
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def test_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    for want in ("01_risk_field.ipynb", "02_local_planning.ipynb", "03_next_best_view.ipynb"):
        assert want in names, f"missing notebook {want} in {NOTEBOOK_DIR}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        assert not cell.get("outputs"), f"{path.name} cell {i} has stored outputs; clear them before committing"
        assert cell.get("execution_count") is None, f"{path.name} cell {i} has an execution count; clear outputs"
    first = next(c for c in nb.cells if c.cell_type == "code")
    assert "RISKVIEW_NOTEBOOK_QUICK" in first.source, f"{path.name}: the first code cell must read the QUICK flag"


def _image_outputs(cell) -> list:
    return [o for o in cell.get("outputs", []) if o.get("output_type") == "display_data"
            and "image/png" in o.get("data", {})]


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_and_ends_with_a_picture(path, kernel_env):
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name=KERNEL_NAME,
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as e:
        pytest.fail(f"{path.name} failed:\n{str(e)[-4000:]}")
    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: error outputs {[(o.ename, o.evalue) for o in errors]}"
    assert _image_outputs(code[-1]), f"{path.name}: the last code cell shows no image/png picture"
    for o in _image_outputs(code[-1]):
        assert len(o["data"]["image/png"]) > 1000, f"{path.name}: the final picture is (nearly) empty"
