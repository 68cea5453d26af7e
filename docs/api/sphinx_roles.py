"""A Griffe extension for the API reference: Sphinx roles in docstrings become code spans.

The docstrings cross-reference in Sphinx's style (``:class:`~snakejax.model.spec.WormSpec```,
``:func:`evaluate```, ``:pep:`562```); mkdocstrings would print the role as text.  This turns
each into a code span of the name as Sphinx would show it (``~`` keeps the last component) and
a PEP into "PEP N", before the docstrings are parsed.  Loaded by ``mkdocs.yml``.
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|data|attr|obj|exc|const|pep):`([^`]+)`")


def _plain(match: re.Match) -> str:
    role, target = match.group(1), match.group(2).strip()
    if role == "pep":
        return f"PEP {target}"
    if "<" in target and target.endswith(">"):  # :class:`text <target>`
        return f"`{target.split('<')[0].strip()}`"
    if target.startswith("~"):
        target = target[1:].rsplit(".", 1)[-1]
    return f"`{target}`"


def plain_roles(text: str) -> str:
    return ROLE.sub(_plain, text)


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = plain_roles(obj.docstring.value)
