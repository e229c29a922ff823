"""The package's front door: a light, lazy top level; no citation of files outside the project."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import lapctl

ROOT = Path(__file__).resolve().parents[1]
API = ("make_policy", "make_env", "LaparoscopeArm", "ENV_IDS", "TaskSpec", "LapctlError")


def test_the_top_level_re_exports_the_working_api() -> None:
    from lapctl.kinematics import LaparoscopeArm
    from lapctl.policies import make_policy
    from lapctl.task import ENV_IDS, RECOVER_ENV_ID, TRACK_ENV_ID, TaskSpec, make_env

    assert set(API) | {"__version__", "RECOVER_ENV_ID", "TRACK_ENV_ID"} <= set(dir(lapctl))
    assert set(API) <= set(lapctl.__all__)
    assert lapctl.make_policy is make_policy and lapctl.make_env is make_env
    assert lapctl.LaparoscopeArm is LaparoscopeArm and lapctl.TaskSpec is TaskSpec
    assert lapctl.ENV_IDS == (RECOVER_ENV_ID, TRACK_ENV_ID) == ENV_IDS
    assert lapctl.TRACK_ENV_ID == "lapctl/LapTrack-v0"
    assert isinstance(lapctl.__version__, str)
    try:
        lapctl.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:  # pragma: no cover
        raise AssertionError("an unknown attribute must raise AttributeError")


#: Modules that must import without the heavy dependencies, and what each may not load.
LIGHT_MODULES = {
    # the top level registers the envs, and re-exports the rest lazily
    "lapctl": ("pinocchio", "coal", "pybullet", "torch", "ray"),
    # vision needs only numpy and OpenCV; the task's vocabulary needs no simulator
    "lapctl.vision": ("pinocchio", "coal", "pybullet", "torch"),
    "lapctl.task": ("pinocchio", "coal", "pybullet", "torch"),
}


@pytest.mark.parametrize("module", sorted(LIGHT_MODULES))
def test_light_modules_import_no_heavy_dependency(module: str) -> None:
    code = (
        f"import sys, {module}\n"
        "assert 'lapctl/LapTrack-v0' in __import__('gymnasium').registry\n"
        f"heavy = [m for m in {LIGHT_MODULES[module]!r} if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_no_file_cites_a_design_document_outside_the_project() -> None:
    cited = []
    for folder in ("lapctl", "docs"):
        for path in (ROOT / folder).rglob("*"):
            if "_build" in path.parts:
                continue
            if path.is_file() and path.suffix in {".py", ".rst", ".md", ".txt", ".toml", ".c"}:
                if re.search(r"DESIGN\.md", path.read_text(errors="replace")):
                    cited.append(str(path.relative_to(ROOT)))
    assert not cited, f"these files cite DESIGN.md, which is not in the project: {cited}"
