"""Pictures of scored rollouts: side views, GIFs, learning curves, and the interactive 3D page.

:func:`write_view` writes the self-contained 3D page of a controller (``snakejax view``);
:func:`show` returns it for a Jupyter cell.  Both are imported on first use, so importing
this package loads nothing heavy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {"show": "view", "write_view": "view", "View": "view"}

if TYPE_CHECKING:
    from .view import View, show, write_view


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'snakejax.viz' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


__all__ = ["View", "show", "write_view"]
