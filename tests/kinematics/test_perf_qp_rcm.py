"""benchmarks/perf_qp.py --rcm-only writes the software-RCM record (a tiny run)."""

import json
import os
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "perf_qp.py"


def test_perf_qp_rcm_only_records_every_arm_and_variant(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(SCRIPT.parents[1])}
    args = ["--rcm-only", "--problems", "8", "--repeats", "1", "--rcm-steps", "4"]
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *args, "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=240,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    record = json.loads((tmp_path / "perf_qp_rcm.json").read_text())
    rows = record["rcm_follower"]
    assert {(r["arm"], r["variant"]) for r in rows} == {
        (a, v)
        for a in ("lbr-iiwa", "panda")
        for v in ("all constraints", "no clearance rows", "via qpsolvers", "cavity floor (D)")
    }
    assert all((r["ratio_to_plane"] is None) == (r["variant"] != "cavity floor (D)") for r in rows)
    for r in rows:
        assert r["step_us"] > 0 and r["ratio_to_ibvs_daqp"] > 0
        assert r["rcm_max_m"] <= 0.5e-3
    assert not (tmp_path / "perf_qp.json").exists()  # the IBVS record is left alone
    assert "ratio" in (tmp_path / "perf_qp_rcm.md").read_text()
