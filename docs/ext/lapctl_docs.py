"""Sphinx helpers of the lapctl docs.

* ``.. lapctl-presets::`` renders the DQN presets of
  :data:`lapctl.policies.dqn.config.PRESETS` as a table, so the training page
  always shows the values ``lapctl train --preset`` uses.
* ``.. lapctl-results:: PATH`` renders a recorded results file of
  ``benchmarks/results/`` (Markdown: headings, paragraphs, pipe tables,
  inline code) as part of the page (its ``# title`` left out), so the docs always show the recorded
  numbers and the commands that produced them. A missing file is an error.
* NamedTuple fields: autodoc documents each field of a ``NamedTuple`` as an
  attribute ("Alias for field number 0"), and napoleon documents the class's
  ``Attributes:`` section as attributes too, which Sphinx reports as duplicate
  objects. :func:`namedtuple_fields` moves the descriptions of an
  ``Attributes:`` (or ``Fields:``) section of a NamedTuple onto its fields.
* Sentence-like first lines: napoleon reads the first line of an attribute
  or property docstring as ``type: description``, so "Discrete actions of
  the task: 6 for recovery" would get the type "Discrete actions of the
  task". lapctl gives types as annotations, never inline;
  :func:`restore_inline_colon` puts such a sentence back together.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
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


def _inline(text: str) -> list[nodes.Node]:
    """Markdown inline code (backticks) as literals; everything else as plain text."""
    out: list[nodes.Node] = []
    for i, part in enumerate(text.split("`")):
        if part:
            out.append(nodes.literal(part, part) if i % 2 else nodes.Text(part))
    return out


def _row(cells: list[str], header: bool = False) -> nodes.row:
    row = nodes.row()
    for cell in cells:
        entry = nodes.entry()
        entry += nodes.paragraph("", "", *_inline(cell))
        row += entry
    return row


def _table(lines: list[str]) -> nodes.table:
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
    if len(rows) > 1 and all(set(c) <= set(":- ") for c in rows[1]):
        head, body = rows[:1], rows[2:]
    else:
        head, body = [], rows
    ncols = max(len(r) for r in rows)
    table = nodes.table(classes=["lapctl-results"])
    group = nodes.tgroup(cols=ncols)
    table += group
    for _ in range(ncols):
        group += nodes.colspec(colwidth=1)
    if head:
        thead = nodes.thead()
        thead += _row(head[0] + [""] * (ncols - len(head[0])))
        group += thead
    tbody = nodes.tbody()
    for r in body:
        tbody += _row(r + [""] * (ncols - len(r)))
    group += tbody
    return table


def markdown_to_nodes(text: str) -> list[nodes.Node]:
    """The subset of Markdown the results files use, as docutils nodes."""
    out: list[nodes.Node] = []
    block: list[str] = []
    kind = ""

    def flush() -> None:
        nonlocal block, kind
        if block and kind == "table":
            out.append(_table(block))
        elif block:
            out.append(nodes.paragraph("", "", *_inline(" ".join(s.strip() for s in block))))
        block, kind = [], ""

    for line in text.splitlines():
        if not line.strip():
            flush()
        elif line.startswith("# "):
            flush()  # the file's title: the page gives its own heading
        elif line.lstrip().startswith("#"):
            flush()
            title = line.lstrip("# ").strip()
            out.append(nodes.rubric("", "", *_inline(title)))
        elif line.lstrip().startswith("|"):
            if kind != "table":
                flush()
            kind = "table"
            block.append(line)
        else:
            if kind == "table":
                flush()
            kind = "text"
            block.append(line)
    flush()
    return out


class ResultsDirective(SphinxDirective):
    """Render one recorded results file (Markdown) of ``benchmarks/results/``."""

    required_arguments = 1
    has_content = False

    def run(self) -> list[nodes.Node]:
        rel, path = self.env.relfn2path(self.arguments[0])
        self.env.note_dependency(rel)
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read()
        except OSError as exc:
            raise self.error(f"lapctl-results: cannot read {self.arguments[0]!r}: {exc}") from exc
        container = nodes.container(classes=["lapctl-results"])
        shown = os.path.relpath(path, os.path.dirname(os.path.abspath(self.env.srcdir)))
        container += nodes.paragraph(
            "", "", nodes.Text("Recorded in "), nodes.literal(shown, shown), nodes.Text(":")
        )
        container.extend(markdown_to_nodes(text))
        return [container]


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


def _sentence_like(text: str) -> bool:
    return " " in text and text[:1].isupper() and not any(c in text for c in "|[]")


def restore_inline_colon(
    app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]
) -> None:
    """``autodoc-process-docstring`` handler (runs after napoleon's)."""
    if what not in {"attribute", "data", "property"}:
        return
    for i, line in enumerate(lines):
        if line.startswith(":type: ") and _sentence_like(line[len(":type: ") :]):
            sentence = line[len(":type: ") :]
            del lines[i]
            if i and not lines[i - 1].strip():
                del lines[i - 1]
            first = next((j for j, ln in enumerate(lines) if ln.strip()), None)
            if first is None:
                lines.insert(0, sentence)
            else:
                lines[first] = f"{sentence}: {lines[first].lstrip()}"
            return


def setup(app: Any) -> dict[str, Any]:
    """Register the directives and handlers."""
    app.add_directive("lapctl-presets", PresetsDirective)
    app.add_directive("lapctl-results", ResultsDirective)
    app.connect("autodoc-process-docstring", namedtuple_fields, priority=400)
    app.connect("autodoc-process-docstring", restore_inline_colon, priority=600)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
