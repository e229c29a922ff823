"""The scripts under examples/ run and print what they promise."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

# script -> a line (fragment) its output must contain
EXPECTED = {
    "kinematics_tour.py": "camera Jacobian shape: (6, 4)",
    "env_rollout.py": "success 3/3 (continuous IBVS, scenario A)",
    "track_marker.py": "tracked 21 frames: median centre error",
    "compare_controllers.py": "| controller | task | scen. |",
}


def test_every_example_is_tested() -> None:
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECTED)


@pytest.mark.parametrize("script", sorted(EXPECTED))
def test_example_runs(script: str) -> None:
    env = dict(os.environ, MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / script)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert EXPECTED[script] in proc.stdout, proc.stdout[-2000:]
