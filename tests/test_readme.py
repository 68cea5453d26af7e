"""Every ```python block of README.md runs as written.

The blocks are taken in order and executed as one script in a fresh interpreter, in an empty
folder (with ``docs/`` linked in, so the shipped controllers are where the README names them),
as a reader pasting them into one session would.  The blocks keep tiny budgets (a short
objective, the permeable body, a population of 4), so the run takes well under a minute once
their kernels are in the cache (``SNAKEJAX_CACHE``, passed through).
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


def python_blocks(text: str) -> list[str]:
    return [m.group(1) for m in FENCE.finditer(text)]


def test_the_readme_has_python_examples():
    blocks = python_blocks((ROOT / "README.md").read_text())
    assert len(blocks) >= 4, blocks
    code = "\n".join(blocks)
    for name in ("sj.resolve_controller", "sj.evaluate", "sj.TrainConfig", "sj.train(", "sj.viz.show", "sweep(plan"):
        assert name in code, f"the README's Python examples no longer show {name}"


def test_readme_python_blocks_run_in_order(tmp_path):
    blocks = python_blocks((ROOT / "README.md").read_text())
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n\n".join(f"# --- README block {i + 1}\n{b}" for i, b in enumerate(blocks)))
    work = tmp_path / "work"
    work.mkdir()
    (work / "docs").symlink_to(ROOT / "docs")  # read only: the shipped controllers, as the README names them
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)}  # SNAKEJAX_CACHE, if set, passes through
    proc = subprocess.run([sys.executable, str(script)], cwd=work, env=env, capture_output=True, text=True,
                          timeout=1800)  # a hang guard, not a deadline
    assert proc.returncode == 0, f"README's python blocks failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    assert (work / "runs" / "readme-cma" / "best_controller.json").is_file()
    assert (work / "lee2009_view.html").is_file()
    assert (work / "sweeps" / "readme" / "sweep.csv").is_file()
