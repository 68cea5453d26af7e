"""The package's layout is its data path: each stage imports only the stages before it.

model → physics → control → kernel → task → engine → witness → search → viz → run → train → cli (``kernel``
compiles the engine's jaxprs; the task stage calls it; ``witness`` scores the task's objective in
outside engines).  An import from a later stage
("an arrow back up") would let physics depend on, say, the objective, and is a defect.
"""

import ast
import pathlib

import snakejax

PKG = pathlib.Path(snakejax.__file__).parent
ORDER = ["model", "physics", "control", "kernel", "task", "engine", "witness", "search", "viz", "run", "train", "cli"]


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "snakejax" and parts[1] in ORDER else None


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: pathlib.Path):
    mod = _module_name(path)
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target] if node.module else [f"{target}.{a.name}" for a in node.names]
            yield from ((node.lineno, n) for n in names)
        elif isinstance(node, ast.Import):
            yield from ((node.lineno, a.name) for a in node.names)


def test_no_stage_imports_a_later_stage():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        src = _stage(_module_name(path))
        if src is None:
            continue
        for line, target in _imports(path):
            dst = _stage(target)
            if dst is not None and ORDER.index(dst) > ORDER.index(src):
                bad.append(f"{path.relative_to(PKG)}:{line} ({src}) imports {target} ({dst})")
    assert not bad, "imports against the data path:\n" + "\n".join(bad)


def test_single_engine_and_stage_folders():
    """One physics engine, ``snakejax.physics`` (no ``soa.py``, ``physics/spatial.py`` or
    ``integrate.py`` beside it), and the subpackages are exactly the stages of ``ORDER`` (``train``
    is a single module)."""
    assert not (PKG / "soa.py").exists() and not (PKG / "physics" / "soa.py").exists()
    assert not (PKG / "physics" / "spatial.py").exists() and not (PKG / "integrate.py").exists()
    stages = {p.parent.name for p in PKG.rglob("*.py") if p.parent != PKG}
    assert stages == {"model", "physics", "control", "kernel", "task", "engine", "witness", "search", "viz", "run", "cli"}


def test_every_module_imports():
    """Every module of the package imports (a moved module leaves no dangling import behind)."""
    import importlib
    import pkgutil

    for m in pkgutil.walk_packages(snakejax.__path__, "snakejax."):
        if not m.name.endswith("__main__"):
            importlib.import_module(m.name)
