"""Sphinx configuration of the lapctl documentation.

The API reference documents every object once, in the module that defines it
(``lapctl.kinematics.arm.LaparoscopeArm``); the packages' ``__init__`` pages
carry only their docstrings. Cross-references to the public, re-exported names
(``:class:`lapctl.kinematics.LaparoscopeArm```) are resolved to the defining
module by :func:`_resolve_reexport`, so the concept pages can use the short
names users import.
"""

import importlib
import os
import sys

sys.path.insert(0, os.path.abspath(".."))
sys.path.insert(0, os.path.abspath("ext"))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "lapctl"
author = "lapctl developers"
copyright = "2026, lapctl developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "lapctl_docs",
]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
nitpicky = False
exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []


def _canonical_name(target: str) -> str | None:
    """The defining module's name for a re-exported ``lapctl`` object, or ``None``."""
    parts = target.split(".")
    if parts[0] != "lapctl":
        return None
    module = None
    i = len(parts)
    while i > 0:  # the longest importable module prefix
        try:
            module = importlib.import_module(".".join(parts[:i]))
            break
        except ImportError:
            i -= 1
    if module is None or i == len(parts):
        return None
    # walk the attributes; the deepest one that knows where it was defined
    # (classes, functions, methods) names the rest
    obj, canonical = module, None
    for j in range(i, len(parts)):
        obj = getattr(obj, parts[j], None)
        if obj is None:
            break
        owner = getattr(obj, "__module__", None)
        qualname = getattr(obj, "__qualname__", None)
        if isinstance(owner, str) and owner.startswith("lapctl") and isinstance(qualname, str):
            canonical = ".".join([owner, qualname, *parts[j + 1 :]])
    return canonical if canonical != target else None


def _resolve_reexport(app, env, node, contnode):  # type: ignore[no-untyped-def]
    """``missing-reference`` handler: retry a ``py`` reference under its defining module.

    A short name in a docstring (``:class:`Thresholds```) is looked up in the
    module (and class) the docstring belongs to, as Python would.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    domain = env.get_domain("py")
    module, cls = node.get("py:module"), node.get("py:class")
    candidates = [target]
    if not target.startswith("lapctl.") and module:
        if cls:
            candidates.append(f"{module}.{cls}.{target}")
        candidates.append(f"{module}.{target}")
    for full in candidates:
        canonical = _canonical_name(full)
        if canonical is None and full.startswith("lapctl.") and full.count(".") >= 2:
            # data and constants carry no __module__: look for the one documented
            # object under the same package with the same trailing name
            prefix, tail = full.rsplit(".", 1)
            found = [
                k for k in domain.objects if k.startswith(prefix + ".") and k.endswith("." + tail)
            ]
            canonical = found[0] if len(found) == 1 else None
        if canonical is not None and canonical in domain.objects:
            return domain.resolve_xref(
                env, node["refdoc"], app.builder, node["reftype"], canonical, node, contnode
            )
    return None


def setup(app):  # type: ignore[no-untyped-def]
    """Register the cross-reference resolver."""
    app.connect("missing-reference", _resolve_reexport)
    return {"parallel_read_safe": True}
