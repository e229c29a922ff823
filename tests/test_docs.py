"""The documentation builds with warnings as errors and covers every public module."""

from __future__ import annotations

import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import lapctl

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_docs_build_without_warnings(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", "-q",
         str(DOCS), str(tmp_path / "html")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert (tmp_path / "html" / "index.html").is_file()


def _public_modules() -> set[str]:
    names = {"lapctl"}
    for info in pkgutil.walk_packages(lapctl.__path__, prefix="lapctl."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.add(info.name)
    return names


def test_every_public_module_is_in_the_api_reference() -> None:
    documented = set()
    for page in (DOCS / "api").glob("*.rst"):
        documented |= set(re.findall(r"^\.\. automodule:: (\S+)", page.read_text(), re.M))
    missing = sorted(_public_modules() - documented)
    assert not missing, f"add these modules to a page under docs/api/: {missing}"


def test_examples_are_shown_in_the_docs() -> None:
    pages = "\n".join(p.read_text() for p in DOCS.rglob("*.rst"))
    shown = set(re.findall(r"literalinclude:: \S*examples/(\S+\.py)", pages))
    scripts = {p.name for p in (ROOT / "examples").glob("*.py")}
    assert scripts <= shown, f"not shown in the docs: {sorted(scripts - shown)}"
