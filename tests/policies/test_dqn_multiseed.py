"""Multi-seed training: ``lapctl train --seeds`` on the process pool and on Ray."""

import json
import sys

import numpy as np
import pytest
from safetensors.numpy import load_file

from lapctl import _provenance
from lapctl.cli import main
from lapctl.errors import CheckpointError, ConfigurationError, MissingDependencyError
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.multiseed import parse_seeds, seed_dir, train_seeds
from lapctl.policies.dqn.trainer import read_log

TIMING_COLUMNS = {"steps_per_s", "wall_s"}


def tiny_config(**overrides):
    """A budget with gradient updates in it: learning starts at step 2, one update per step."""
    values = dict(
        episodes=2,
        max_steps=5,
        learning_starts=2,
        batch_size=2,
        train_every=1,
        target_update_every=2,
        replay_capacity=64,
        image_size=32,
    )
    values.update(overrides)
    return DQNConfig.from_preset("improved", **values)


def log_without_timing(folder):
    return [
        {k: v for k, v in r.items() if k not in TIMING_COLUMNS}
        for r in read_log(folder / "log.csv")
    ]


def weights(folder):
    return load_file(str(folder / "model.safetensors"))


@pytest.fixture(scope="module")
def local_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    result = train_seeds(tiny_config(), out, [3, 4], backend="local", workers=2)
    return out, result


def test_parse_seeds():
    assert parse_seeds("1,2,3") == [1, 2, 3]
    assert parse_seeds("0,4-6") == [0, 4, 5, 6]
    for bad in ("", "a", "1,1", "3-1", "-2", "1,,x"):
        with pytest.raises(ConfigurationError):
            parse_seeds(bad)


def test_local_pool_writes_seed_folders_curves_and_summary(local_runs):
    out, result = local_runs
    assert [r.seed for r in result.runs] == [3, 4]
    for seed in (3, 4):
        folder = seed_dir(out, seed)
        for name in ("config.json", "log.csv", "checkpoint.pt", "model.safetensors"):
            assert (folder / name).is_file()
        assert json.loads((folder / "config.json").read_text())["seed"] == seed
    assert (out / "curves.png").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [3, 4] and summary["backend"] == "local"
    assert [r["episodes"] for r in summary["runs"]] == [2, 2]
    assert all(r["updates"] > 0 and r["wall_s"] > 0 for r in summary["runs"])
    assert {"mean", "std", "min", "max"} <= set(summary["success_rate_100"])
    assert summary["git_commit"] is None or len(summary["git_commit"]) == 40
    # different seeds, different runs
    assert log_without_timing(seed_dir(out, 3)) != log_without_timing(seed_dir(out, 4))


def test_same_seed_same_run_on_ray_and_in_process(local_runs, tmp_path):
    pytest.importorskip("ray")
    out, _ = local_runs
    ray_out = tmp_path / "ray"
    result = train_seeds(tiny_config(), ray_out, [3, 4], backend="ray", workers=2)
    assert json.loads((ray_out / "summary.json").read_text())["backend"] == "ray"
    seq_out = tmp_path / "seq"
    train_seeds(tiny_config(), seq_out, [4], backend="local", workers=1)
    for seed in (3, 4):
        assert log_without_timing(seed_dir(ray_out, seed)) == log_without_timing(
            seed_dir(out, seed)
        )
        w_ray, w_local = weights(seed_dir(ray_out, seed)), weights(seed_dir(out, seed))
        assert w_ray.keys() == w_local.keys()
        assert all(np.array_equal(w_ray[k], w_local[k]) for k in w_ray)
    assert log_without_timing(seed_dir(seq_out, 4)) == log_without_timing(seed_dir(out, 4))
    assert [r.updates for r in result.runs] == [
        json.loads((seed_dir(out, s) / "model.json").read_text())["updates"] for s in (3, 4)
    ]


def test_cli_resume_every_seed_folder(tmp_path, capsys):
    out = tmp_path / "runs"
    base = ["train", "--preset", "paper", "--max-steps", "4", "--out", str(out), "--no-progress"]
    assert main([*base, "--seeds", "1,2", "--episodes", "2", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "seed 1: 2 episodes" in text and "seed 2: 2 episodes" in text
    assert main([*base, "--seeds", "1,2", "--episodes", "2"]) == 2  # refuses to overwrite
    assert "already holds a training run" in capsys.readouterr().err
    assert main([*base, "--seeds", "1,2", "--resume", "--episodes", "3", "--workers", "1"]) == 0
    for seed in (1, 2):
        assert [r["episode"] for r in read_log(seed_dir(out, seed) / "log.csv")] == ["1", "2", "3"]
    summary = json.loads((out / "summary.json").read_text())
    assert [r["episodes"] for r in summary["runs"]] == [3, 3]
    assert summary["preset"] == "paper" and "--resume" in summary["command"]
    # an ordinary run folder: the single-run resume works on it
    assert main(["train", "--resume", "--episodes", "4", "--out", str(seed_dir(out, 1))]) == 0
    # a total below one seed's played episodes is refused before any seed trains:
    # seed 1 (at 4) would train to 5 before seed 2 (at 6) is reached
    assert main(["train", "--resume", "--episodes", "6", "--out", str(seed_dir(out, 2))]) == 0
    before = (seed_dir(out, 1) / "log.csv").read_bytes()
    capsys.readouterr()
    assert main([*base, "--seeds", "1,2", "--resume", "--episodes", "5", "--workers", "1"]) == 2
    assert "episodes 5 is below the 6 episodes the run" in capsys.readouterr().err
    assert (seed_dir(out, 1) / "log.csv").read_bytes() == before


def test_resume_of_a_missing_seed_folder_fails_before_training(tmp_path):
    with pytest.raises(CheckpointError, match="seed_7"):
        train_seeds(None, tmp_path, [7])
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--seed", "1", "--seeds", "1,2"], "exclusive"),
        (["--backend", "ray"], "need --seeds"),
        (["--workers", "2"], "need --seeds"),
        (["--seeds", "1,x"], "--seeds takes integers"),
        (["--seeds", "1,2", "--address", "ray://h:1"], "--address needs --backend ray"),
        (["--seeds", "1,2", "--workers", "0"], "--workers must be >= 1"),
    ],
)
def test_bad_multiseed_arguments_exit_2_with_one_line(tmp_path, capsys, extra, message):
    out = tmp_path / "x"
    assert main(["train", "--episodes", "1", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not out.exists()


def test_missing_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(MissingDependencyError, match=r"lapctl\[ray\]"):
        train_seeds(tiny_config(), tmp_path, [1], backend="ray")
    assert not any(tmp_path.iterdir())


def test_bad_api_arguments():
    with pytest.raises(ConfigurationError, match="backend"):
        train_seeds(tiny_config(), "x", [1], backend="dask")
    with pytest.raises(ConfigurationError, match="distinct"):
        train_seeds(tiny_config(), "x", [1, 1])
    with pytest.raises(ConfigurationError, match="workers"):
        train_seeds(tiny_config(), "x", [1], workers=0)


def test_every_seed_card_names_the_commit_the_multi_seed_run_started_from(tmp_path, monkeypatch):
    # HEAD when the multi-seed run starts, then as a seed's trainer would read it later
    # (a commit made while the seeds train)
    heads = iter(["c" * 40])
    monkeypatch.setattr(_provenance, "git_commit", lambda: next(heads, "d" * 40))
    done = []
    train_seeds(
        tiny_config(), tmp_path, [1, 2], backend="local", workers=1, on_seed_done=done.append
    )
    assert [r.seed for r in done] == [1, 2] and done[0].episodes == 2
    assert json.loads((tmp_path / "summary.json").read_text())["git_commit"] == "c" * 40
    for s in (1, 2):
        card = json.loads((seed_dir(tmp_path, s) / "model.json").read_text())
        assert card["git_commit"] == "c" * 40
        assert card["git_commits"] == [{"at_episode": 0, "git_commit": "c" * 40}]
