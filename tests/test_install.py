"""A built wheel, installed (not editable) into a fresh virtual environment, runs from an
unrelated directory: scenarios, scenes and maps travel as package data.

The fresh venv sees the current environment's third-party packages through a ``.pth`` file
(no downloads, seconds), but not its drake_riskview: the package comes only from the wheel."""

import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


def _build_wheel(tmp_path: Path) -> Path:
    """Build the wheel from a copy of the sources (the checkout stays clean)."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(REPO / "drake_riskview", src / "drake_riskview",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-build-isolation", "--no-deps", "-q",
                    "-w", str(tmp_path / "wheel"), str(src)], check=True, capture_output=True)
    (whl,) = (tmp_path / "wheel").glob("drake_riskview-*.whl")
    return whl


def _fresh_venv(tmp_path: Path) -> Path:
    """A venv without pip whose site-packages points at this interpreter's (for the dependencies)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    (lib,) = (venv / "lib").glob("python*/site-packages")
    (lib / "_riskview_test_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return venv


def test_wheel_runs_from_an_unrelated_directory(tmp_path):
    whl = _build_wheel(tmp_path)
    names = zipfile.ZipFile(whl).namelist()
    for data in ("drake_riskview/models/package.xml", "drake_riskview/models/scenarios/tiny_room.yaml",
                 "drake_riskview/models/scenes/tiny_room/tiny_room.sdf",
                 "drake_riskview/models/maps/tiny_room.ply", "drake_riskview/models/benchmarks/quick.yaml"):
        assert data in names
    venv = _fresh_venv(tmp_path)
    py = venv / "bin" / "python"
    # Without the checkout on PYTHONPATH (pip would take it for the installed package and skip).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(DRAKE_ALLOW_NETWORK="none", MPLBACKEND="Agg")
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(whl)],
                   check=True, capture_output=True, env=env)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run([str(py), "-c", "import drake_riskview; print(drake_riskview.__file__)"],
                           cwd=elsewhere, env=env, check=True, capture_output=True, text=True)
    assert Path(where.stdout.strip()).is_relative_to(venv)
    run = subprocess.run([str(venv / "bin" / "drake-riskview"), "run", "--scenario", "tiny_room",
                          "--drive-only", "--frames", "1", "--no-progress", "--out", "out"],
                         check=False, cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert (elsewhere / "out" / "metrics.json").is_file()
    assert (elsewhere / "out" / "topdown.png").is_file()
