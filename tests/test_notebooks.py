"""The research notebooks of notebooks/ run: each is executed from top to bottom in a fresh
kernel of this very Python (nbclient + ipykernel), and any cell that raises fails the test.

The kernel starts in notebooks/, as under Jupyter, and the notebooks write their files to
the folder named by JAXEST_NOTEBOOK_OUT (a temporary folder here). Each notebook is paired
with a jupytext percent-format source (``notebooks/NAME.py``, the file a review reads): the
committed notebooks must carry no outputs and hold exactly the cells of their sources (after
editing either, ``jupytext --sync notebooks/*.py``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jupytext
import nbformat
from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.util import run_sync

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "notebooks"
NAMES = ("01_quickstart.ipynb", "02_tuning.ipynb", "03_thesis_chapter4.ipynb")
CELL_TIMEOUT = 600  # s per cell: generous, a hung kernel still ends the test


class _ThisPython(KernelSpecManager):
    """Every kernel name starts ipykernel in the interpreter running the tests, so that the
    notebooks see the same installed packages whatever kernelspecs the machine has."""

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        return KernelSpec(
            argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            display_name=f"Python ({sys.executable})", language="python",
        )


def test_the_committed_notebooks_are_their_sources_without_outputs():
    assert sorted(p.name for p in FOLDER.glob("*.ipynb")) == sorted(NAMES)
    assert sorted(p.name for p in FOLDER.glob("*.py")) == sorted(
        n.replace(".ipynb", ".py") for n in NAMES)
    for name in NAMES:
        nb = nbformat.read(FOLDER / name, as_version=4)
        nbformat.validate(nb)
        source = jupytext.read(FOLDER / name.replace(".ipynb", ".py"))
        cells = lambda book: [(c.cell_type, c.source) for c in book.cells]  # noqa: E731
        assert cells(nb) == cells(source), f"{name} and its .py differ: jupytext --sync"
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(not c.outputs and c.execution_count is None for c in code), name


def _executes_without_errors(name, tmp_path, monkeypatch):
    nb = nbformat.read(FOLDER / name, as_version=4)
    # a last cell that reports the kernel's interpreter
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.executable)"))
    monkeypatch.setenv("JAXEST_NOTEBOOK_OUT", str(tmp_path))
    km = AsyncKernelManager(kernel_name="python3", kernel_spec_manager=_ThisPython())
    client = NotebookClient(nb, km=km, timeout=CELL_TIMEOUT, allow_errors=False,
                            resources={"metadata": {"path": str(FOLDER)}})
    t0 = time.perf_counter()
    try:
        client.execute()  # raises CellExecutionError, naming the cell, on the first failure
    finally:  # a kernel manager passed in is not shut down by the client (2 GB each)
        run_sync(km.shutdown_kernel)(now=True)
    seconds = time.perf_counter() - t0
    print(f"{name}: executed in {seconds:.1f} s")

    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert nb.cells[-1].outputs[0]["text"].strip() == sys.executable
    figures = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.data]
    assert figures, f"{name} drew no inline figure"
    tables = [o for o in outputs if "text/markdown" in o.get("data", {})]
    assert tables, f"{name} printed no table"


# One class per notebook: pytest-xdist's --dist loadscope keeps a class on one worker but
# gives different classes to different workers, so the three notebooks (~100 s each) run
# side by side instead of one after another on one worker at the end of the suite.
class TestQuickstart:
    def test_executes_without_errors(self, tmp_path, monkeypatch):
        _executes_without_errors(NAMES[0], tmp_path, monkeypatch)


class TestTuning:
    def test_executes_without_errors(self, tmp_path, monkeypatch):
        _executes_without_errors(NAMES[1], tmp_path, monkeypatch)


class TestThesisChapter4:
    def test_executes_without_errors(self, tmp_path, monkeypatch):
        _executes_without_errors(NAMES[2], tmp_path, monkeypatch)
