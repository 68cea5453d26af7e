"""Execute every notebook in ``notebooks/`` top to bottom at the CI budget.

``SNAKEJAX_NOTEBOOK_BUDGET=ci`` switches each notebook to a tiny run; outputs go to a
temporary folder (``SNAKEJAX_NOTEBOOK_OUT``) and compiled functions to the shared
persistent cache (``SNAKEJAX_JAX_CACHE``, as in ``conftest.py``).  A notebook passes when no
cell raises and every cell that draws (``show(fig)``, ``Image``) rendered its figure inline.  The notebooks in the repository
must carry no outputs.
"""

from __future__ import annotations

import pathlib
import time

import nbformat
import pytest
from nbclient import NotebookClient

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
IMAGE_TYPES = ("image/png", "image/gif")


def test_all_four_notebooks_present_and_stripped():
    names = [p.stem for p in NOTEBOOKS]
    assert names == ["01_quickstart", "02_annealing", "03_gradients_vs_annealing", "04_slopes_and_chaos"]
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: outputs not stripped"


# The gradient and slope notebooks take 1-3 min each: slow; the quickstart and annealing
# notebooks run by default.
HEAVY = {"03_gradients_vs_annealing", "04_slopes_and_chaos"}


@pytest.mark.parametrize(
    "path", [pytest.param(p, marks=pytest.mark.slow) if p.stem in HEAVY else p for p in NOTEBOOKS],
    ids=[p.stem for p in NOTEBOOKS],
)
def test_notebook_runs_at_ci_budget(path, tmp_path, monkeypatch):
    monkeypatch.setenv("SNAKEJAX_NOTEBOOK_BUDGET", "ci")
    monkeypatch.setenv("SNAKEJAX_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    NotebookClient(nb, timeout=1800, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    print(f"{path.name}: {time.perf_counter() - t0:.1f} s")
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    errors = [o for o in outputs if o.output_type == "error"]
    assert not errors, errors[0]

    def has_image(cell):
        return any(
            o.output_type in ("display_data", "execute_result") and any(t in o.get("data", {}) for t in IMAGE_TYPES)
            for o in cell.outputs
        )

    plotting = [c for c in nb.cells if c.cell_type == "code" and "def show(" not in c.source]
    plotting = [c for c in plotting if "show(" in c.source or "Image(" in c.source]
    assert plotting, f"{path.name} draws nothing"
    missing = [c.source.splitlines()[0] for c in plotting if not has_image(c)]
    assert not missing, f"{path.name}: cells rendered no figure inline: {missing}"
    assert "budget ci" in "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
