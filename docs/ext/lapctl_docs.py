"""Sphinx helpers of the lapctl docs.

* ``.. lapctl-presets::`` renders the DQN presets of
  :data:`lapctl.policies.dqn.config.PRESETS` as a table, so the training page
  always shows the values ``lapctl train --preset`` uses.
* NamedTuple fields: autodoc documents each field of a ``NamedTuple`` as an
  attribute ("Alias for field number 0"), and napoleon documents the class's
  ``Attributes:`` section as attributes too, which Sphinx reports as duplicate
  objects. :func:`namedtuple_fields` moves the descriptions of an
  ``Attributes:`` (or ``Fields:``) section of a NamedTuple onto its fields.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective


def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int):
        return f"{value:,}".replace(",", " ")
    return f"``{value}``"


class PresetsDirective(SphinxDirective):
    """A table of every field of the DQN presets, one column per preset."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        from lapctl.policies.dqn.config import PRESETS, DQNConfig

        names = list(PRESETS)
        skip = {"preset"}
        lines = [".. list-table::", "   :header-rows: 1", ""]
        lines.append("   * - field")
        lines.extend(f"     - ``{n}``" for n in names)
        for f in dataclasses.fields(DQNConfig):
            if f.name in skip:
                continue
            values = [getattr(PRESETS[n], f.name) for n in names]
            differs = len({repr(v) for v in values}) > 1
            label = f"**{f.name}**" if differs else f.name
            lines.append(f"   * - {label}")
            lines.extend(f"     - {_fmt(v)}" for v in values)
        container = nodes.container()
        self.state.nested_parse(StringList(lines, source="lapctl-presets"), 0, container)
        return list(container.children)


_SECTION = re.compile(r"^(\s*)(Attributes|Fields):\s*$")
_ENTRY = re.compile(r"^(\w+)\s*(?:\([^)]*\))?\s*:\s*(.*)$")
_ALIAS = re.compile(r"^Alias for field number \d+$")


def _split_fields(lines: list[str]) -> tuple[list[str], dict[str, list[str]]]:
    """Remove a Google ``Attributes:``/``Fields:`` section; return the rest and its entries."""
    for i, line in enumerate(lines):
        m = _SECTION.match(line)
        if not m:
            continue
        indent = len(m.group(1))
        j = i + 1
        while j < len(lines) and (
            not lines[j].strip() or len(lines[j]) - len(lines[j].lstrip()) > indent
        ):
            j += 1
        entries: dict[str, list[str]] = {}
        current: list[str] | None = None
        body = [ln for ln in lines[i + 1 : j]]
        entry_indent = min((len(b) - len(b.lstrip()) for b in body if b.strip()), default=0)
        for b in body:
            if b.strip() and len(b) - len(b.lstrip()) == entry_indent:
                e = _ENTRY.match(b.strip())
                if e is None:
                    return lines, {}
                current = entries.setdefault(e.group(1), [])
                current.append(e.group(2))
            elif current is not None:
                current.append(b.strip())
        return lines[:i] + lines[j:], entries
    return lines, {}


def _is_namedtuple(obj: Any) -> bool:
    return isinstance(obj, type) and issubclass(obj, tuple) and hasattr(obj, "_fields")


def namedtuple_fields(
    app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]
) -> None:
    """``autodoc-process-docstring`` handler (runs before napoleon's)."""
    if what == "class" and _is_namedtuple(obj):
        rest, entries = _split_fields(lines)
        if entries and set(entries) <= set(obj._fields):
            lines[:] = rest
    elif what == "attribute" and len(lines) <= 2 and lines and _ALIAS.match(lines[0].strip()):
        owner_name, _, field = name.rpartition(".")
        module_name, _, cls_name = owner_name.rpartition(".")
        try:
            owner = getattr(importlib.import_module(module_name), cls_name)
        except (ImportError, AttributeError, ValueError):
            return
        if _is_namedtuple(owner) and owner.__doc__:
            import inspect

            _, entries = _split_fields(inspect.cleandoc(owner.__doc__).splitlines())
            if field in entries:
                lines[:] = [" ".join(s for s in entries[field] if s), ""]


def setup(app: Any) -> dict[str, Any]:
    """Register the directives and handlers."""
    app.add_directive("lapctl-presets", PresetsDirective)
    app.connect("autodoc-process-docstring", namedtuple_fields, priority=400)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
