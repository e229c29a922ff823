"""The suites (`lapctl bench --suite ...`) and the scripts under benchmarks/ run end to end
with tiny counts and write their records."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.multiseed import seed_dir, train_seeds

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
SMALL = ["--image-size", "64", "--workers", "1", "--quiet"]


#: `lapctl bench` in a fresh process (the suites' records and journals, signals, SIGKILL)
BENCH = [sys.executable, "-m", "lapctl.cli", "bench"]


def run_bench(*args, cwd):
    return subprocess.run([*BENCH, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def run_script(name, *args, cwd):
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc


def check_record(meta, script):
    assert script in meta["command"]
    assert meta["commit"] is None or len(meta["commit"]) == 40
    assert meta["machine"]["cpu_count"] >= 1


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """Three tiny runs of one setting (seeds 1-3), at the 64 px image size of SMALL."""
    root = tmp_path_factory.mktemp("runs")
    config = DQNConfig.from_preset("paper", episodes=2, max_steps=3, image_size=64)
    train_seeds(config, root / "paper", [1, 2, 3], workers=1)
    return root


def test_suite_scenarios(tmp_path):
    out = tmp_path / "out"
    proc = run_bench(
        "--suite", "scenarios", "--episodes", "1", *SMALL, "--out", str(out), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    for name in (
        "results.json",
        "results.csv",
        "results.md",
        "meta.json",
        "suite.json",
        "suite.md",
    ):
        assert (out / name).is_file(), name
    assert (out / "success.png").is_file()
    cells = json.loads((out / "results.json").read_text())
    assert {c["task"] for c in cells} == {"recover"}
    assert {c["scenario"] for c in cells} == {"A", "B", "C"}
    assert {"random", "ibvs", "ibvs-discrete", "ibvs-oracle"} <= {c["controller"] for c in cells}
    suite = json.loads((out / "suite.json").read_text())
    check_record(suite["meta"], "lapctl bench --suite scenarios")
    assert len(suite["rows"]) == len(cells)
    assert "steps to success" in proc.stdout and "| ibvs-oracle | A |" in proc.stdout


def test_suite_table2(tmp_path):
    out = tmp_path / "out"
    args = ["--track-episodes", "1", "--scenarios", "A", "--trajectories", "line", *SMALL]
    proc = run_bench("--suite", "table2", *args, "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    cells = json.loads((out / "results.json").read_text())
    assert {(c["task"], c["scenario"], c["trajectory"]) for c in cells} == {("track", "A", "line")}
    assert "ibvs-gated" in {c["controller"] for c in cells}  # the tracking-only controller joins
    check_record(json.loads((out / "meta.json").read_text()), "lapctl bench --suite table2")
    assert (out / "suite.md").read_text().startswith("# suite_table2")


def test_two_dqn_models_side_by_side(tmp_path, tiny_runs):
    out = tmp_path / "out"
    models = ",".join(
        f"{name}={seed_dir(tiny_runs / 'paper', s) / 'model.safetensors'}"
        for name, s in (("paper", 1), ("improved", 2))
    )
    args = ["--episodes", "1", "--scenarios", "A", "--controllers", "random,dqn"]
    args += ["--dqn-models", models, *SMALL, "--out", str(out)]
    proc = run_bench("--suite", "scenarios", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    cells = json.loads((out / "results.json").read_text())
    assert sorted(c["controller"] for c in cells) == ["dqn-improved", "dqn-paper", "random"]


def test_suite_training_curves(tmp_path, tiny_runs):
    out = tmp_path / "out"
    proc = run_script(
        "suite_training_curves.py", "--root", str(tiny_runs), "--window", "1", "--out", str(out),
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for name in ("summary.json", "summary.csv", "summary.md", "curves_paper_recover_A.png"):
        assert (out / name).is_file(), name
    data = json.loads((out / "summary.json").read_text())
    check_record(data["meta"], "suite_training_curves.py")
    (group,) = data["groups"]
    assert group["seeds"] == [1, 2, 3] and [r["episodes"] for r in group["runs"]] == [2, 2, 2]
    # fewer seeds than --min-seeds: a clear error, exit 2
    proc = run_script(
        "suite_training_curves.py", "--root", str(tiny_runs), "--min-seeds", "4",
        "--out", str(tmp_path / "none"), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 2 and "no group of run folders has 4 seeds" in proc.stderr
    # a second setting (the same logs under another gamma): its own group, and both together
    import shutil

    other = tmp_path / "other"
    for run in sorted((tiny_runs / "paper").glob("seed_*")):
        shutil.copytree(run, other / run.name)
        data = json.loads((other / run.name / "config.json").read_text())
        data["config"]["gamma"] = 0.5
        (other / run.name / "config.json").write_text(json.dumps(data))
    out2 = tmp_path / "out2"
    proc = run_script(
        "suite_training_curves.py", "--root", str(tiny_runs), "--root", str(other),
        "--window", "1", "--out", str(out2), cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out2 / "summary.json").read_text())
    assert len(data["groups"]) == 2 and data["meta"]["curves_all"] == "curves_all.png"
    assert (out2 / "curves_all.png").stat().st_size > 1000
    assert "All groups in one figure: curves_all.png" in (out2 / "summary.md").read_text()


def test_scaling_smoke(tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    args = ["--controllers", "random", "--episodes", "2", "--batch-size", "1", "--image-size", "64"]
    proc = run_script("scaling.py", *args, "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "scaling.json").read_text())
    assert set(data["timings_s"]) == {"local-1", "local-2", "ray-1", "ray-2"}
    assert data["identical_results"] is True
    assert "local-1 / local-2 (total)" in data["speedups"]
    check_record(data, "scaling.py")
    assert (out / "scaling.md").is_file()


def test_bad_controller_is_one_line_exit_2(tmp_path):
    proc = run_bench(
        "--suite", "scenarios", "--controllers", "nope", "--out", str(tmp_path / "o"), cwd=tmp_path
    )
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "unknown controller 'nope'" in lines[0]


def test_dqn_experiments_table(tmp_path, tiny_runs):
    runs = [str(tiny_runs / "paper" / f"seed_{s}") for s in (1, 2)]
    out = tmp_path / "exp"
    proc = run_script("dqn_experiments.py", *runs, "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "summary.json").read_text())
    assert [r["seed"] for r in data["runs"]] == [1, 2]
    first = data["runs"][0]
    # the tiny runs differ from the paper preset in exactly these fields
    assert first["changed"] == {"image_size": 64, "max_steps": 3}
    assert first["episodes"] == 2 and first["success_at"]["250"] is None
    assert sum(first["last_200_failures"].values()) <= 2
    assert "| ep 250 |" in (out / "summary.md").read_text()
    proc = run_script("dqn_experiments.py", str(tmp_path), "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2 and "not a training run folder" in proc.stderr


def _load_perf_dqn(monkeypatch):
    import importlib.util

    monkeypatch.syspath_prepend(str(BENCHMARKS))  # where it finds _common
    spec = importlib.util.spec_from_file_location("perf_dqn", BENCHMARKS / "perf_dqn.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_perf_dqn_improved_rules_keep_sb3s_schedule(monkeypatch):
    """The improved agent of perf_dqn differs from SB3's algorithm only in how it learns."""
    perf = _load_perf_dqn(monkeypatch)
    sb3, improved = perf.paper_config(None), perf.improved_config(None)
    schedule = (
        "batch_size",
        "replay_capacity",
        "learning_starts",
        "train_every",
        "target_update_every",
        "epsilon_start",
        "epsilon_end",
        "epsilon_decay_steps",
        "move_loss_weight",
        "random_warmup",
        "loss",
        "max_grad_norm",
    )
    assert {f: getattr(improved, f) for f in schedule} == {f: getattr(sb3, f) for f in schedule}
    rules = DQNConfig.from_preset("improved")
    for field in ("optimizer", "learning_rate", "gamma", "double_dqn", "n_step"):
        assert getattr(improved, field) == getattr(rules, field) != getattr(sb3, field)
    assert improved.feature_loss_weight == rules.feature_loss_weight > 0


def test_perf_dqn_runs_both_algorithms_and_records_them(tmp_path):
    out = tmp_path / "perf"
    proc = run_script(
        "perf_dqn.py",
        *("--steps", "40", "--max-steps", "8", "--threads", "1", "--skip-sb3"),
        *("--algorithms", "sb3,improved", "--precision", "fp32", "--inference-repeats", "3"),
        *("--out", str(out)),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    record = json.loads(out.with_suffix(".json").read_text())
    assert set(record["totals"]) == {"lapctl (fp32)", "lapctl improved (fp32)"}
    assert [r["algorithm"] for r in record["runs"]["lapctl improved (fp32)"]] == ["improved"]
    assert all(t["steps"] >= 40 for t in record["totals"].values())
    assert "| lapctl improved (fp32) | 0 |" in out.with_suffix(".md").read_text()
    bad = run_script("perf_dqn.py", "--algorithms", "fast", cwd=tmp_path)
    assert bad.returncode == 2 and "--algorithms must list" in bad.stderr


def test_suite_runs_the_fine_tuned_models_beside_the_shipped_one(tmp_path):
    from lapctl.policies.dqn.policy import FINE_TUNED_MODEL_PATHS, shipped_model_path

    out = tmp_path / "out"
    args = ["--episodes", "1", "--scenarios", "A,C", "--controllers", "dqn", "--dqn-fine-tuned"]
    args += ["--workers", "1", "--quiet", "--no-plots", "--out", str(out)]
    proc = run_bench("--suite", "scenarios", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    cells = json.loads((out / "results.json").read_text())
    assert sorted((c["controller"], c["scenario"]) for c in cells) == [
        ("dqn", "A"),
        ("dqn", "C"),
        ("dqn-fine-tuned", "A"),
        ("dqn-fine-tuned", "C"),
    ]
    entries = {e["label"]: e for e in json.loads((out / "meta.json").read_text())["controllers"]}
    assert entries["dqn-fine-tuned"]["dqn_model"] == {
        "A": str(shipped_model_path("A")),
        "C": str(FINE_TUNED_MODEL_PATHS["C"]),
    }
    # the fine-tuned models alone, the same episodes as beside the shipped one
    alone = tmp_path / "alone"
    only = [*args[:5], "dqn-fine-tuned", *args[6:-1], str(alone)]
    proc = run_bench("--suite", "scenarios", *only, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    solo = json.loads((alone / "results.json").read_text())
    assert [c["controller"] for c in solo] == ["dqn-fine-tuned", "dqn-fine-tuned"]
    beside = [c for c in cells if c["controller"] == "dqn-fine-tuned"]
    key = ("scenario", "episode_success", "episode_center_error_px")
    assert [{k: c[k] for k in key} for c in solo] == [{k: c[k] for k in key} for c in beside]
    no_flag = [a for a in only if a != "--dqn-fine-tuned"]
    bad = run_bench("--suite", "scenarios", *no_flag[:-1], str(tmp_path / "y"), cwd=tmp_path)
    assert bad.returncode == 2 and "needs --dqn-fine-tuned" in bad.stderr
    model = str(shipped_model_path("A"))
    bad = run_bench("--suite", "scenarios", *only[:-1], str(tmp_path / "z"), "--dqn-model", model,
                     cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 2 and "alone runs the shipped fine-tuned" in bad.stderr
    small = run_bench(
        "--suite", "scenarios", *args[:-2], *SMALL, "--out", str(tmp_path / "x"), cwd=tmp_path
    )
    assert small.returncode == 2 and "--dqn-fine-tuned needs --image-size 128" in small.stderr


def test_dqn_failures_replays_every_recorded_failure(tmp_path, tiny_runs):
    import shutil

    model = seed_dir(tiny_runs / "paper", 1) / "model.safetensors"
    record = tmp_path / "record"
    args = ["--episodes", "4", "--scenarios", "A", "--controllers", "dqn", "--no-plots"]
    args += ["--dqn-model", str(model), *SMALL, "--out", str(record)]
    proc = run_bench("--suite", "scenarios", *args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    cell = json.loads((record / "results.json").read_text())[0]

    def failures(folder, *extra):
        out = tmp_path / f"failures_{folder.name}"
        proc = run_script(
            "dqn_failures.py", "--results", str(folder), "--out", str(out), *extra, cwd=tmp_path
        )
        return proc, out

    proc, out = failures(record, "--all-starts")
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "failures.json").read_text())
    check_record(report, "dqn_failures.py")
    assert report["model"] == str(model) and report["episodes"] == 4
    # the untrained model fails; every recorded failure is replayed and ends as recorded
    assert report["failures"] == 4 - cell["successes"] > 0
    assert report["replays_agree"]
    failed = [i for i, ok in enumerate(cell["episode_success"]) if not ok]
    assert [f["index"] for f in report["episodes_failed"]] == failed
    for f in report["episodes_failed"]:
        recorded = cell["episode_center_error_px"][f["index"]]
        assert f["final_center_error_px"] == pytest.approx(recorded, abs=1e-6)
        assert f["ending"] in ("timeout", "out of box") and f["steps"] == len(f["actions"])
        assert len(f["q_start"]) == 6 and len(f["start"]) == 3
        if f["ending"] == "out of box" and f["steps"] == 1:
            assert len(f["one_step"]) == 6 and f["actions"][0] not in f["survive_step1"]
    c = report["classes"]
    assert c["first_step"] + c["later"] + c["timeout"] == report["failures"]
    assert report["starts"]["n"] == 4 and (out / "failures.png").stat().st_size > 0
    starts = report["starts"]
    assert 0 <= starts["hard_failed"] <= min(starts["hard"], report["failures"])
    assert "Hard starts" in (out / "failures.md").read_text()
    assert "every replay failed again" in (out / "failures.md").read_text()

    # a lapctl bench / eval record: no controller list, one model per scenario
    bench = tmp_path / "bench"
    shutil.copytree(record, bench)
    meta = json.loads((bench / "meta.json").read_text())
    del meta["controllers"]
    meta["dqn_model"] = {"A": str(model)}
    (bench / "meta.json").write_text(json.dumps(meta))
    proc, out_b = failures(bench)
    assert proc.returncode == 0, proc.stderr
    again = json.loads((out_b / "failures.json").read_text())
    assert again["model"] == str(model) and again["episodes_failed"] == report["episodes_failed"]
    other = tmp_path / "other"
    shutil.copytree(bench, other)
    cells = json.loads((other / "results.json").read_text())
    cells[0]["controller"] = "ibvs"
    (other / "results.json").write_text(json.dumps(cells))
    proc, _ = failures(other, "--label", "ibvs")
    assert proc.returncode == 2 and "only DQN is labelled 'dqn'" in proc.stderr

    # a record whose seed is not the one its episodes came from does not reproduce
    meta["seed"] = 1
    (bench / "meta.json").write_text(json.dumps(meta))
    proc, out_b = failures(bench)
    assert proc.returncode == 1
    assert "did NOT reproduce the record" in (out_b / "failures.md").read_text()

    proc, _ = failures(tmp_path / "nope")
    assert proc.returncode == 2 and "cannot read" in proc.stderr and "Traceback" not in proc.stderr
    no_meta = tmp_path / "no_meta"
    no_meta.mkdir()
    shutil.copy(record / "results.json", no_meta / "results.json")
    proc, _ = failures(no_meta)
    assert proc.returncode == 2 and "meta.json" in proc.stderr and "Traceback" not in proc.stderr
    proc, _ = failures(record, "--label", "random")
    assert proc.returncode == 2 and "no recovery cell of 'random'" in proc.stderr
    cells = json.loads((bench / "results.json").read_text())
    del cells[0]["episode_success"]
    (bench / "results.json").write_text(json.dumps(cells))
    proc, _ = failures(bench)
    assert proc.returncode == 2 and "lacks per-episode successes" in proc.stderr


def _fake_record(folder, cells, command="suite"):
    folder.mkdir(parents=True)
    keys = dict(trajectory="-", success_rate=0.5, ci95=[0.1, 0.9], mean_steps=7.0)
    rows = [
        dict(keys, controller=c, task="recover", scenario=s, episodes=4, successes=2,
             center_error_px=3.0)
        for c, s in cells
    ]  # fmt: skip
    (folder / "results.json").write_text(json.dumps(rows))
    (folder / "meta.json").write_text(json.dumps({"command": command, "commit": None, "seed": 0}))


def test_ship_model_writes_and_extends_cards(tmp_path, tiny_runs):
    import shutil

    models = tmp_path / "models"
    run = seed_dir(tiny_runs / "paper", 1)
    ev = tmp_path / "eval"
    _fake_record(ev, [("dqn", "A")], command="lapctl eval tiny")
    # options may come between the run and the records
    ship = ["--models-dir", str(models), "--command-note", "hi", str(ev)]
    proc = run_script("ship_model.py", str(run), "--name", "tiny", *ship, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (models / "tiny.safetensors").read_bytes() == (run / "model.safetensors").read_bytes()
    assert (models / "tiny.json").stat().st_mode & 0o044 == 0o044  # readable by all, as before
    card = json.loads((models / "tiny.json").read_text())
    assert [e["command"] for e in card["evaluation"]] == ["lapctl eval tiny"]
    md = (models / "MODEL_CARD_tiny.md").read_text()
    assert "- (hi)" in md and "| recover | A | - | 4 | 50.00 % | [10.00, 90.00] | 7.0 |" in md

    suite = tmp_path / "suite"
    cells = [("dqn", "A"), ("dqn", "B"), ("dqn-fine-tuned", "A"), ("dqn-fine-tuned", "B")]
    _fake_record(suite, cells)
    add = ["--add-eval", "tiny", str(suite), "--models-dir", str(models)]
    proc = run_script("ship_model.py", *add, cwd=tmp_path)
    assert proc.returncode == 2 and "pick one with --label" in proc.stderr
    weights = (models / "tiny.safetensors").stat().st_mtime_ns
    fine_b = [*add, "--label", "dqn-fine-tuned", "--scenarios", "B"]
    proc = run_script("ship_model.py", *fine_b, str(suite), cwd=tmp_path)  # twice in one call
    assert proc.returncode == 0, proc.stderr
    proc = run_script("ship_model.py", *fine_b, cwd=tmp_path)  # and again
    assert proc.returncode == 0 and "already on the card" in proc.stderr
    card = json.loads((models / "tiny.json").read_text())
    assert len(card["evaluation"]) == 2 and card["evaluation"][1]["label"] == "dqn-fine-tuned"
    assert [c["scenario"] for c in card["evaluation"][1]["cells"]] == ["B"]
    # other cells of the same record, or another controller's, are new evaluations
    proc = run_script("ship_model.py", *add, "--label", "dqn-fine-tuned", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    proc = run_script("ship_model.py", *add, "--label", "dqn", "--scenarios", "B", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    card = json.loads((models / "tiny.json").read_text())
    assert [(e.get("label"), [c["scenario"] for c in e["cells"]]) for e in card["evaluation"]] == [
        (None, ["A"]),
        ("dqn-fine-tuned", ["B"]),
        ("dqn-fine-tuned", ["A", "B"]),
        ("dqn", ["B"]),
    ]
    md2 = (models / "MODEL_CARD_tiny.md").read_text()
    assert md2.startswith(md.rstrip("\n")) and "(rows labelled `dqn-fine-tuned`)" in md2
    assert (models / "tiny.safetensors").stat().st_mtime_ns == weights

    def fails(*args, message):
        proc = run_script("ship_model.py", *args, cwd=tmp_path)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr

    # a stage kept by --snapshot-every ships with the card of that stage
    import torch

    from lapctl.policies.dqn.checkpoint import save_model
    from lapctl.policies.dqn.network import QMoveNetwork

    staged = tmp_path / "staged"
    shutil.copytree(run, staged)
    (staged / "snapshots").mkdir(exist_ok=True)
    torch.manual_seed(5)
    snap = save_model(staged / "snapshots" / "ep1.safetensors", QMoveNetwork(6, 64), None, {})
    ship_snap = [str(staged), "--name", "tiny_snap", "--snapshot", "1", *ship]
    proc = run_script("ship_model.py", *ship_snap, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (models / "tiny_snap.safetensors").read_bytes() == snap.read_bytes()
    card = json.loads((models / "tiny_snap.json").read_text())
    with (staged / "log.csv").open() as fh:
        first = next(csv.DictReader(fh))
    assert (card["episodes"], card["final_episodes"]) == (1, 2)
    assert card["total_steps"] == int(first["total_steps"]) and card["updates"] == 0
    assert card["snapshot"] == "snapshots/ep1.safetensors"
    fails(str(staged), "--name", "t2", "--snapshot", "9", *ship, message="has no episode 9")
    # a snapshot that records its updates (lapctl train writes them) is taken at its word
    save_model(snap, QMoveNetwork(6, 64), None, {"updates": "7"})
    proc = run_script("ship_model.py", *ship_snap, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((models / "tiny_snap.json").read_text())["updates"] == 7

    fails("--add-eval", "nope", str(suite), "--models-dir", str(models), message="no shipped model")
    fails(*add, "--label", "dqn", "--note", "x", message="--note: not with --add-eval")
    fails(*add, "--label", "nobody", message="no cells of nobody")
    bad = tmp_path / "bad"
    _fake_record(bad, [("dqn", "A")])
    (bad / "results.json").write_text("[1, 2]")
    fails("--add-eval", "tiny", str(bad), "--models-dir", str(models), message="not a results")
    empty_run = tmp_path / "empty_run"
    empty_run.mkdir()
    shutil.copy(run / "model.json", empty_run / "model.json")
    fails(str(empty_run), str(ev), "--models-dir", str(models), message="cannot read the run's")
    partial = json.loads((run / "model.json").read_text())
    del partial["preset"]
    (empty_run / "model.json").write_text(json.dumps(partial))
    shutil.copy(run / "model.safetensors", empty_run / "model.safetensors")
    out2 = tmp_path / "models2"
    fails(str(empty_run), str(ev), "--models-dir", str(out2), message="lacks or mangles")
    assert not out2.exists() or not any(out2.iterdir())  # nothing half-written
    shutil.rmtree(suite)
    fails(*add, "--label", "dqn", message="cannot read")


def test_a_killed_suite_run_resumes_to_the_same_record(tmp_path):
    """SIGKILL mid-run (process pool), then --resume: the missing batches play, same record."""
    import os
    import signal
    import time

    args = ["--controllers", "random", "--scenarios", "A", "--episodes", "40", "--batch-size", "2"]
    whole = tmp_path / "whole"
    proc = run_bench("--suite", "scenarios", *args, *SMALL, "--out", str(whole), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (whole / "partial.jsonl").exists()  # a finished run leaves no journal

    cut = tmp_path / "cut"
    journal = cut / "partial.jsonl"
    pool = [*SMALL, "--workers", "2"]  # the pool's on_batch path (the last --workers wins)
    killed = subprocess.Popen(
        [*BENCH, "--suite", "scenarios", *args, *pool, "--out", str(cut)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the kill takes the pool's workers too
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and killed.poll() is None:
            if journal.exists() and journal.read_text().count('"batch"') >= 2:
                break
            time.sleep(0.01)
        assert killed.poll() is None, "the run finished before it could be cut off"
        import shutil

        workers = (
            subprocess.run(
                ["pgrep", "-P", str(killed.pid)], capture_output=True, text=True
            ).stdout.split()
            if shutil.which("pgrep")
            else []
        )
        killed.kill()  # the main process alone: its workers must not outlive it
        killed.wait(timeout=30)
        if sys.platform.startswith("linux") and workers:

            def alive(pid):  # a zombie waiting for init to reap it has ended
                try:
                    return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
                except (OSError, IndexError):
                    return False

            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and any(alive(w) for w in workers):
                time.sleep(0.1)
            assert not any(alive(w) for w in workers), "orphaned workers outlive the run"
    finally:
        # whatever is left of the group (nothing, when the workers followed their parent)
        try:
            os.killpg(killed.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        killed.wait(timeout=30)
    saved = journal.read_text().count('"batch"')
    assert 2 <= saved < 20 and not (cut / "results.json").exists()

    again = run_bench("--suite", "scenarios", *args, *pool, "--out", str(cut), cwd=tmp_path)
    assert again.returncode == 2 and "--resume" in again.stderr  # never overwritten silently
    resumed = run_bench(
        "--suite", "scenarios", *args, *pool, "--out", str(cut), "--resume", cwd=tmp_path
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming: {saved} of 20 batches" in resumed.stderr
    assert not journal.exists()
    a = json.loads((whole / "results.json").read_text())
    b = json.loads((cut / "results.json").read_text())
    for key in ("episode_success", "episode_center_error_px", "successes", "mean_steps"):
        assert a[0][key] == b[0][key], key
    meta = json.loads((cut / "suite.json").read_text())["meta"]
    first, then = (s["command"] for s in meta["segments"])
    assert meta["command"] == first and "--resume" not in first and then == first + " --resume"
    assert meta["wall_s"] == pytest.approx(sum(s["wall_s"] for s in meta["segments"]), abs=1e-2)
    finished = run_bench(
        "--suite", "scenarios", *args, *pool, "--out", str(cut), "--resume", cwd=tmp_path
    )
    assert finished.returncode == 2 and "nothing to resume" in finished.stderr


def test_perf_sim_compares_the_uncut_and_the_cut_shaft(tmp_path):
    proc = run_script(
        "perf_sim.py", "--steps", "3", "--start-states", "2", "--out", str(tmp_path), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((tmp_path / "perf_sim.json").read_text())["rows"]
    render = {r["what"]: r["median"] for r in rows if r["group"] == "render"}
    for scenario in ("A", "C"):
        what = f"render at start states, {scenario} 128px (2 states)"
        assert render[f"{what}, shaft uncut (before)"] > 0
        assert render[f"{what}, shaft cut (shipped)"] > 0
        # the same frames: the cut only changes which triangle draws an edge pixel
        assert render[f"{what}, channel values that differ (of {2 * 128 * 128 * 3})"] <= 10
    # the instrument was on screen (its marker, visible in A, hidden in C)
    assert render["render at start states, A 128px (2 states), marker pixels (mean)"] > 20
    assert render["render at start states, C 128px (2 states), marker pixels (mean)"] == 0


def test_compare_records_tells_the_same_run_from_another(tmp_path):
    def record(name, success, errors, commit):
        d = tmp_path / name
        d.mkdir()
        cell = {
            "controller": "dqn",
            "task": "recover",
            "scenario": "A",
            "trajectory": "-",
            "episode_success": success,
            "episode_center_error_px": errors,
            "env_step_ms": 5.0,
            "step_ms": 1.0,
        }
        other = {**cell, "controller": "ibvs"}  # only in this record: not compared
        (d / "results.json").write_text(json.dumps([cell, other] if name == "b" else [cell]))
        (d / "meta.json").write_text(json.dumps({"commit": commit}))
        return d

    a = record("a", [True, True, False], [0.5, 0.25, None], "c1")
    b = record("b", [True, True, False], [0.5, 0.25, None], "c2")
    c = record("c", [True, False, False], [0.5, 9.0, None], "c3")
    same = run_script(
        "compare_records.py", str(a), str(b), "--out", str(tmp_path / "o"), cwd=tmp_path
    )
    assert same.returncode == 0, same.stderr
    assert "every one of 3 episodes ends the same" in same.stdout
    rows = json.loads((tmp_path / "o" / "compare.json").read_text())["rows"]
    assert [(r["controller"], r["same_success"], r["same_final_error"]) for r in rows] == [
        ("dqn", 3, 3)
    ]
    differ = run_script("compare_records.py", str(a), str(c), cwd=tmp_path)
    assert differ.returncode == 1 and "1 episodes end differently" in differ.stderr
    allowed = run_script("compare_records.py", str(a), str(c), "--allow-differences", cwd=tmp_path)
    assert allowed.returncode == 0 and "| 3 | 2 | 2 | 2 / 1 |" in allowed.stdout
    (tmp_path / "bad.json").write_text("{")
    bad = run_script("compare_records.py", str(a), str(tmp_path / "bad.json"), cwd=tmp_path)
    assert bad.returncode == 2 and "not JSON" in bad.stderr and "Traceback" not in bad.stderr


def test_dqn_precision_times_acting_in_the_episodes_and_names_the_cpu(tmp_path, tiny_runs):
    model = seed_dir(tiny_runs / "paper", 1) / "model.safetensors"
    out = tmp_path / "prec"
    args = ["--model", str(model), "--scenarios", "A", "--episodes", "2", "--timing-frames"]
    proc = run_script(
        "dqn_precision.py",
        *args,
        "4",
        "--timing-rounds",
        "1",
        "--precisions",
        "fp32",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    rec = json.loads(out.with_suffix(".json").read_text())
    check_record(rec, "dqn_precision.py")
    assert rec["precisions"] == ["fp32"]
    assert isinstance(rec["machine"]["bf16_native"], bool) and rec["machine"]["cpu_capability"]
    from lapctl._provenance import cpu_model

    assert rec["machine"]["cpu_model"] == cpu_model()
    (cell,) = rec["cells"]
    assert cell["agreement"] is None and cell["episodes"] == 2
    t = rec["timing"]["fp32"]
    # every step of both episodes was timed in the loop; the frames kept were timed again
    assert t["in_episodes"]["n"] == cell["frames"] >= 2
    assert 0 < t["in_episodes"]["median_ms"] and t["plain"]["n"] == min(4, cell["frames"])
    assert "in the episodes" in out.with_suffix(".md").read_text()
    bad = run_script("dqn_precision.py", "--precisions", "fp16", "--out", str(out), cwd=tmp_path)
    assert bad.returncode == 2 and "fp32, bf16 and/or onnxruntime" in bad.stderr


def test_dqn_precision_compares_torch_with_onnx_runtime(tmp_path, tiny_runs):
    model = seed_dir(tiny_runs / "paper", 1) / "model.safetensors"
    out = tmp_path / "ort"
    proc = run_script(
        "dqn_precision.py",
        *("--model", str(model), "--scenarios", "A", "--episodes", "2"),
        *("--timing-frames", "3", "--timing-rounds", "1"),
        *("--precisions", "fp32,onnxruntime", "--out", str(out)),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["precisions"] == ["fp32", "onnxruntime"]
    import onnxruntime

    assert rec["machine"]["onnxruntime"] == onnxruntime.__version__
    fp32, ort = rec["cells"]
    # the same episodes, and each variant's every frame asked of the other
    assert (fp32["precision"], ort["precision"]) == ("fp32", "onnxruntime")
    assert fp32["successes"] == ort["successes"] and fp32["frames"] == ort["frames"]
    assert fp32["agreement"] == ort["agreement"] == 1.0
    assert rec["timing"]["onnxruntime"]["plain"]["median_ms"] > 0
    md = out.with_suffix(".md").read_text()
    assert "float32 on ONNX Runtime" in md and "| A | onnxruntime | 2 |" in md


def test_suite_markdown_names_every_machine_of_a_resumed_run():
    from lapctl.evaluation.suite import suite_markdown

    amd = {"platform": "Linux-b", "cpu_model": "AMD EPYC", "cpu_count": 2, "python": "3.11.7"}
    meta = {
        "command": "lapctl bench --suite table2",
        "commit": "abc",
        "commits": ["abc", "def"],
        "machine": amd,
        "backend": "local",
        "workers": 2,
        "wall_s": 12.0,
    }
    one = suite_markdown("t", meta, "TABLE\n")
    assert "machine: Linux-b, AMD EPYC, 2 CPUs, Python 3.11.7;" in one and "not recorded" not in one
    both = suite_markdown("t", {**meta, "machines": [None, amd]}, "TABLE\n")
    assert "machines: not recorded; Linux-b, AMD EPYC, 2 CPUs" in both
    assert "Commits: `abc`, `def`" in both and both.endswith("TABLE\n")


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_a_background_run_stops_cleanly_on_sigint_and_sigterm(tmp_path, signame):
    """Started with SIGINT ignored (as `cmd &` in a script does), kill -INT and kill -TERM
    still stop a run as Ctrl-C does: status 130, the finished batches kept for --resume."""
    import signal
    import time

    out = tmp_path / "cut"
    journal = out / "partial.jsonl"
    args = ["--controllers", "random", "--scenarios", "A", "--episodes", "200", "--batch-size", "2"]
    proc = subprocess.Popen(
        [*BENCH, "--suite", "scenarios", *args, *SMALL, "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if journal.exists() and journal.read_text().count('"batch"') >= 1:
                break
            time.sleep(0.01)
        assert proc.poll() is None, "the run finished before it could be stopped"
        proc.send_signal(getattr(signal, signame))
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    saved = journal.read_text().count('"batch"')
    assert 1 <= saved < 100 and not (out / "results.json").exists()


def test_perf_vision_records_speed_and_the_camshift_threshold_comparison(tmp_path):
    out = tmp_path / "pv"
    proc = run_script(
        "perf_vision.py", "--frames", "24", "--no-sim", "--out", str(out), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((out / "perf_vision.json").read_text())
    assert [r["image_px"] for r in rec["speed"]] == [512, 128]
    assert rec["sim"] == [] and "--no-sim" in rec["sim_note"]
    for r in rec["camshift_epsilon"]:
        assert r["frames"] == 23 and r["rounds"] == 4
        for name in ("eps_1px", "eps_0.5px"):
            e = r[name]
            # both thresholds track the synthetic marker to a fraction of a pixel
            assert e["lost"] == 0 and 0 <= e["centre_err_px_median"] < 1.0
            assert e["update_ms_median"] > 0
        ratio = r["eps_1px"]["update_ms_median"] / r["eps_0.5px"]["update_ms_median"]
        assert r["time_ratio_1px_over_0.5px"] == pytest.approx(ratio)
    md = (out / "perf_vision.md").read_text()
    assert "| 0.5 px (former) |" in md and "Time ratio 1 px / 0.5 px" in md
    assert not list(out.glob("*.tmp*"))  # written atomically, nothing left over


def test_perf_optics_times_the_optics_against_a_copy_and_the_render(tmp_path):
    proc = run_script("perf_optics.py", "--repeats", "2", "--repeats-512", "1", "--out",
                      str(tmp_path), cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rec = json.loads((tmp_path / "perf_optics.json").read_text())
    check_record(rec["meta"], "benchmarks/perf_optics.py")
    rows = {(r["size_px"], r["what"]): r["median"] for r in rec["rows"]}
    for size in (128, 512):
        for what in ("copy", "optics (defaults)", "optics (all on)", "render", "flat patch",
                     "cavity floor (48 cells)", "cavity floor (24 cells)"):  # fmt: skip
            assert rows[(size, what)] > 0, (size, what)
        assert rows[(size, "(render + optics (defaults)) / render")] > 1
    assert "| 128 px | optics (defaults) / copy |" in (tmp_path / "perf_optics.md").read_text()
    bad = run_script("perf_optics.py", "--repeats", "0", "--out", str(tmp_path), cwd=tmp_path)
    assert bad.returncode == 2 and "--repeats" in bad.stderr
