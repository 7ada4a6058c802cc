"""Every notebook in notebooks/ runs from a fresh kernel (JAXPBA_SMALL=1) and shows pictures.

Each notebook is executed with nbclient in a scratch copy of the notebooks folder (so
files it writes stay out of the repository), and its executed outputs must include at
least one ``image/png`` (a plot or frame shown inline, not only numbers).
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("*.ipynb"))
KERNEL = "python3"
CELL_TIMEOUT = int(os.environ.get("JAXPBA_NOTEBOOK_TIMEOUT", "600"))


@pytest.fixture(scope="module")
def kernel_name():
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from jupyter_client.kernelspec import KernelSpecManager
    if KERNEL not in KernelSpecManager().find_kernel_specs():  # install one into this environment
        subprocess.run([sys.executable, "-m", "ipykernel", "install", "--sys-prefix", "--name", KERNEL],
                       check=True, capture_output=True)
    return KERNEL


def _images(nb):
    n = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for out in cell.get("outputs", []):
            if out.get("output_type") in ("display_data", "execute_result") and "image/png" in out.get("data", {}):
                n += 1
    return n


@pytest.mark.skipif(not NOTEBOOKS, reason="no notebooks in notebooks/")
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_and_shows_pictures(path, kernel_name, tmp_path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient
    work = tmp_path / "notebooks"
    shutil.copytree(NB_DIR, work, ignore=shutil.ignore_patterns(".ipynb_checkpoints"))
    monkeypatch.setenv("JAXPBA_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name=kernel_name,
                            resources={"metadata": {"path": str(work)}})
    client.execute()  # raises CellExecutionError naming the failing cell
    assert _images(nb) > 0, f"{path.name}: no image/png in the executed outputs (show a plot, not only numbers)"
