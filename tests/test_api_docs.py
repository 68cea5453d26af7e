"""The documentation site builds cleanly: ``mkdocs build --strict`` of ``mkdocs.yml`` (the guide's
pages in docs/ and the API reference that mkdocstrings generates from the docstrings).

Strict mode fails on any warning: a broken link between pages, a nav entry without a file, a
docstring the handler cannot read.  The build is offline (no plugin fetches anything) and reads
the package statically (griffe), so it imports no JAX.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings_handlers.python")
pytest.importorskip("material")

# Names each API page must document (an anchor of the rendered page): the public API's core.
EXPECTED = {
    "snakejax": ["snakejax.evaluate", "snakejax.TrainConfig", "snakejax.WormSpec", "snakejax.resolve_controller",
                 "snakejax.rollout_value_and_grad", "snakejax.ObjectiveConfig"],
    "model": ["WormSpec", "ContactParams", "Bumps"],
    "physics": ["simulate", "forward_kinematics"],
    "control": ["ControllerLayout", "GaitConfig", "load_controller"],
    "task": ["ObjectiveConfig", "Outcome"],
    "search": ["AnnealConfig", "Ledger"],
    "witness": ["mujoco_evaluate"],
    "viz": ["show", "write_view"],
}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)  # a hang guard
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-8000:]}"
    return out


def test_the_site_builds_with_every_guide_page(site):
    for page in ("index", "results", "physics", "performance", "view", "cli", "witnesses", "cluster", "development"):
        assert (site / f"{page}.html").is_file(), page
    assert (site / "img" / "gait.png").is_file()


@pytest.mark.parametrize("page", sorted(EXPECTED))
def test_api_pages_document_the_public_names(site, page):
    html = (site / "api" / f"{page}.html").read_text()
    anchors = set(re.findall(r'id="(snakejax[\w.]*)"', html))
    for name in EXPECTED[page]:
        found = name in anchors if name.startswith("snakejax.") else any(a.endswith("." + name) for a in anchors)
        assert found, f"api/{page}.html documents no {name}"
    assert ":class:`" not in html and ":func:`" not in html, f"api/{page}: a Sphinx role was printed as text"
