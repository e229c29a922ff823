"""benchmarks/dqn_vs_ibvs_arms.py: a roll model against IBVS on the same episodes of another arm."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import QMoveNetwork
from lapctl.task import make_env

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "dqn_vs_ibvs_arms.py"


def _run(*args, cwd):
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def test_the_discrete_and_continuous_envs_start_the_same_episodes() -> None:
    kw = dict(image_size=32, arm="lbr-iiwa", scope_angle_deg=30)
    seeds = episode_seeds(0, Cell("dqn", "recover", "A"), 3)
    a = make_env("recover", "A", "discrete", roll=True, **kw)
    b = make_env("recover", "A", "continuous", roll=False, **kw)
    try:
        for s in seeds:
            fa, fb = a.reset(seed=s)[1]["features"], b.reset(seed=s)[1]["features"]
            np.testing.assert_array_equal(fa, fb)
    finally:
        a.close()
        b.close()


def test_a_roll_model_against_ibvs_on_the_iiwa(tmp_path) -> None:
    torch.manual_seed(0)
    cfg = DQNConfig(image_size=64, arm="lbr-iiwa", scope_angle_deg=30, roll=True)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(8, 64), cfg, {"episodes": "0"})
    out = tmp_path / "rec"
    proc = _run("--model", str(model), "--episodes", "3", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((out / "dqn_vs_ibvs_arms.json").read_text())
    assert "dqn_vs_ibvs_arms.py" in rec["command"] and rec["model_episodes"] == 0
    assert rec["env"] == {
        "arm": "lbr-iiwa",
        "scope_angle_deg": 30,
        "scenario": "A",
        "image_size": 64,
    }
    cells = {c["controller"]: c for c in rec["cells"]}
    assert list(cells) == ["dqn", "ibvs-discrete", "ibvs"]
    assert [cells[k]["env_roll"] for k in cells] == [True, True, True]  # the IBVS-QP rolls too
    for c in cells.values():
        assert c["episodes"] == 3 and 0 <= c["ci95"][0] <= c["success_rate"] <= c["ci95"][1] <= 1
        assert c["max_rcm_error_m"] < 5e-4 and c["max_horizon_error_deg"] is not None
    for name, pair in rec["paired"].items():
        assert sum(pair.values()) == 3
        assert pair["both"] + pair["ibvs_only"] == cells[name]["successes"]
    assert "| dqn | True | " in (out / "dqn_vs_ibvs_arms.md").read_text()


def test_an_unknown_controller_exits_2_with_one_line(tmp_path) -> None:
    cfg = DQNConfig(image_size=64, arm="lbr-iiwa", scope_angle_deg=30, roll=True)
    model = save_model(tmp_path / "m.safetensors", QMoveNetwork(8, 64), cfg)
    bad = _run("--model", str(model), "--controllers", "nope", "--out", str(tmp_path), cwd=tmp_path)
    lines = [ln for ln in bad.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert bad.returncode == 2 and len(lines) == 1 and "--controllers must list" in lines[0]
    assert not (tmp_path / "dqn_vs_ibvs_arms.json").exists()
