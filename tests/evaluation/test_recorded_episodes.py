"""Recorded episodes replay: the same seeds give the episodes the cited records hold.

Each case plays a few episodes of a record under ``benchmarks/results/`` again,
through the benchmark's own batch runner, and checks what the record keeps
per episode: success, the final (recovery) or mean (tracking) centring error,
the first episode's marker trace (hence its number of steps) and, for a
failure of the shipped DQN that ``benchmarks/dqn_failures.py`` recorded, its
steps and final error.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.runner import Batch, run_batch

RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"


def _record(name):
    folder = RESULTS / name
    meta = json.loads((folder / "meta.json").read_text())
    cells = json.loads((folder / "results.json").read_text())
    return meta, cells


def _cell(cells, controller, scenario, trajectory="-"):
    (cell,) = [
        c
        for c in cells
        if (c["controller"], c["scenario"], c["trajectory"]) == (controller, scenario, trajectory)
    ]
    return cell


def _replay(meta, recorded, controller, n, dqn_model=None):
    cell = Cell(controller, recorded["task"], recorded["scenario"], recorded["trajectory"])
    seeds = episode_seeds(meta["seed"], cell, recorded["episodes"])[:n]
    batch = Batch(0, cell, tuple(seeds), dqn_model, meta["image_size"], keep_trace_first=True)
    index, results = run_batch(batch)
    assert index == 0 and [r.seed for r in results] == seeds
    return results


def _check(results, recorded, exact_trace=True):
    for i, r in enumerate(results):
        assert r.success == recorded["episode_success"][i], i
        assert r.center_error_px == pytest.approx(
            recorded["episode_center_error_px"][i], rel=1e-9, abs=1e-9
        ), i
    trace = [list(p) for p in results[0].trace_xy]
    assert len(trace) == len(recorded["sample_trace_xy"])  # the first episode's steps
    if exact_trace:
        np.testing.assert_allclose(trace, recorded["sample_trace_xy"], rtol=0, atol=1e-9)


# The quantised controller in C meets a near tie in its first episode, which
# the CPU's BLAS kernel decides: numpy's OpenBLAS picks its kernel at run time
# (SkylakeX, Haswell, Zen...) and their sums round differently. On an AVX2
# machine (Haswell/Zen kernel) two of its moves come in the other order: the
# marker trace differs at step 13 by 0.12, while the number of steps, the
# success and the final error (to 1e-13) are the record's. So that case checks
# what does not depend on the kernel; the others check the trace as well.
@pytest.mark.parametrize(
    "controller,scenario,n,exact_trace",
    [("random", "A", 2, True), ("ibvs", "B", 1, True), ("ibvs-discrete", "C", 1, False)],
)
def test_classical_and_random_recovery_episodes_replay(controller, scenario, n, exact_trace):
    meta, cells = _record("suite_scenarios_5000")
    recorded = _cell(cells, controller, scenario)
    _check(_replay(meta, recorded, controller, n), recorded, exact_trace)


def test_a_tracking_episode_replays():
    meta, cells = _record("suite_table2_500")
    recorded = _cell(cells, "ibvs-discrete", "A", "line")
    (result,) = _replay(meta, recorded, "ibvs-discrete", 1)
    _check([result], recorded)
    assert result.steps == len(recorded["sample_trace_xy"]) - 1


def test_the_shipped_dqn_replays_a_recorded_episode_and_a_recorded_failure():
    meta, cells = _record("suite_scenarios_dqn_5000")
    assert meta["controllers"][0] == {"label": "dqn", "controller": "dqn", "dqn_model": None}
    recorded = _cell(cells, "dqn", "A")
    _check(_replay(meta, recorded, "dqn", 1), recorded)

    # a failure of the shipped model, replayed by dqn_failures.py when it was recorded
    failures = json.loads((RESULTS / "dqn_failures_A" / "failures.json").read_text())
    assert failures["model"] is None and failures["seed"] == meta["seed"] == 0
    failed = failures["episodes_failed"][0]
    cell = Cell("dqn", "recover", failures["scenario"])
    assert episode_seeds(0, cell, failures["episodes"])[failed["index"]] == failed["seed"]
    batch = Batch(0, cell, (failed["seed"],), None, 128, keep_trace_first=True)
    (result,) = run_batch(batch)[1]
    assert not result.success and result.steps == failed["steps"]
    assert result.center_error_px == pytest.approx(failed["final_center_error_px"], abs=1e-9)


@pytest.mark.parametrize(
    "controller,scenario,failure",
    [("ibvs", "C", False), ("ibvs-discrete", "B", True)],
)
def test_two_instrument_recovery_episodes_replay(controller, scenario, failure):
    """``pair_recover_5000``: a recovery of the pair in C (the tracker of both tips) and a
    recorded failure of the quantised IBVS in B (played at the record's earlier commit)."""
    meta, cells = _record("pair_recover_5000")
    recorded = _cell(cells, controller, scenario)
    assert recorded["env_options"]["instruments"] == 2
    cell = Cell(controller, "recover", scenario, "-", (("instruments", 2),))
    seeds = episode_seeds(meta["seed"], cell, recorded["episodes"])
    i = recorded["episode_success"].index(not failure)
    (result,) = run_batch(Batch(0, cell, (seeds[i],), None, recorded["image_size"]))[1]
    assert result.success == (not failure)
    assert result.center_error_px == pytest.approx(
        recorded["episode_center_error_px"][i], rel=1e-9, abs=1e-9
    )
