"""The network and the trainer give what the code before the rewrite gave (tests/policies/data)."""

import hashlib
import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import lapctl
from lapctl.policies.dqn.callbacks import CheckpointCallback
from lapctl.policies.dqn.checkpoint import load_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.trainer import Trainer, read_log

DATA = Path(__file__).parent / "data"
MODELS = Path(lapctl.__file__).parent / "assets" / "models"


def reference_frames() -> np.ndarray:
    frames = []
    for scenario in "ABC":
        env = gymnasium.make("lapctl/LapRecover-v0", scenario=scenario)
        for seed in range(4):
            obs, _ = env.reset(seed=seed)
            frames.append(obs)
            rng = np.random.default_rng(seed)
            for _ in range(2):
                obs, *_ = env.step(int(rng.integers(6)))
                frames.append(obs)
        env.close()
    return np.stack(frames)


@pytest.fixture(scope="module")
def shipped():
    ref = json.loads((DATA / "dqn_shipped_outputs.json").read_text())
    frames = reference_frames()
    assert hashlib.sha256(frames.tobytes()).hexdigest() == ref["frames_sha256"]  # same episodes
    return frames, ref["models"]


@pytest.mark.parametrize("name", ["dqn_recover", "dqn_recover_A", "dqn_recover_B", "dqn_recover_C"])
def test_shipped_models_act_as_before(shipped, name):
    frames, models = shipped
    net = load_model(MODELS / f"{name}.safetensors").network
    with torch.inference_mode():
        out = net(torch.from_numpy(frames))
    ref = models[name]
    assert out.q.argmax(1).tolist() == ref["argmax"] == ref["argmax_separate_heads"]
    np.testing.assert_allclose(out.q.numpy(), np.array(ref["q"]), atol=1e-4, rtol=0)
    np.testing.assert_allclose(
        out.move_logits.numpy(), np.array(ref["move_logits"]), atol=1e-4, rtol=0
    )


RUNS = {
    "improved": dict(target_update_every=4, epsilon_decay_steps=30),
    "paper": dict(target_update_every=3),
}
#: The former code's final weights (``paper``: with its target cache bypassed, see data/README.md).
WEIGHTS_SHA256 = {
    "improved": "4779ec6a62a79f0d21be184aeb6ba27dd1942f5d20be3ef7a714f61cf15be649",
    "paper": "c632cc3c31b1f72ae300a338e87153443e417b18bf635378135d3318cd95e257",
}
#: The former code's logs, every column but the timings (``paper``: the cache bypassed).
LOGS = {"improved": "dqn_log_improved.csv", "paper": "dqn_log_paper_uncached.csv"}
TIMING = {"steps_per_s", "wall_s"}
#: Columns that name the episodes themselves, the same as the former code's with its cache.
EPISODES = ("episode", "scenario", "steps", "total_steps", "return", "success")


def weights_sha256(path: Path) -> str:
    sd = load_model(path).network.state_dict()
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].contiguous().numpy().tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("preset", sorted(RUNS))
def test_a_seed_trains_as_before(tmp_path, preset):
    threads = torch.get_num_threads()
    cfg = DQNConfig.from_preset(
        preset,
        episodes=3,
        max_steps=12,
        learning_starts=8,
        batch_size=8,
        train_every=1,
        replay_capacity=200,
        num_threads=1,
        **RUNS[preset],
    )
    try:
        Trainer(cfg, tmp_path, seed=7).train(callbacks=[CheckpointCallback(every=2)])
    finally:
        torch.set_num_threads(threads)
    got = read_log(tmp_path / "log.csv")
    want = read_log(DATA / LOGS[preset])
    cached = read_log(DATA / f"dqn_log_{preset}.csv")
    assert len(got) == len(want) == len(cached) == 3
    exact = True
    for g, w, c in zip(got, want, cached, strict=True):
        assert [g[k] for k in EPISODES] == [w[k] for k in EPISODES] == [c[k] for k in EPISODES]
        assert g.keys() == w.keys()
        for k in g.keys() - TIMING - set(EPISODES):
            exact &= g[k] == w[k]
            assert float(g[k]) == pytest.approx(float(w[k]), rel=1e-6, abs=1e-9), k
    # torch picks its CPU kernels at run time (torch.backends.cpu.get_cpu_capability():
    # AVX2, AVX512...), and they round differently in the last bits: on an AVX2 machine
    # mean_q differs from the log by about 2e-9 from the first update. Where the log is
    # bit-exact (the kernel that wrote it), so are the weights.
    if exact:
        assert weights_sha256(tmp_path / "model.safetensors") == WEIGHTS_SHA256[preset]
