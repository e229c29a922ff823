"""Training throughput of lapctl's DQN against Stable-Baselines3's, and inference time.

Both agents run the same algorithm: the paper's schedule with SB3's DQN loss
(Huber, gradient norm clipped at 10, which SB3 always uses; the ``paper``
preset itself has the squared error), random actions until learning starts
(``random_warmup``, as SB3) and the move head untrained (``move_loss_weight=0``:
SB3 has none). Measured at 2000 steps with the move
head trained (weight 1, the paper preset's), ours succeeded in 9 of 65
episodes against SB3's 45 of 84: the move head's cross-entropy on the shared
trunk slows the early Q-learning of the paper's schedule. Both use the
network of Table 1, a 20 000-transition buffer, learning from
step 200, one update of batch 64 every 5 steps, the target copied every 200 updates,
RMSprop lr 0.002, gamma 0.9, epsilon 0.1 (the paper's schedule), on the same
env (``lapctl/LapRecover-v0``, scenario A), one after the other in one run
with the same torch thread count. Reported: env steps per second over the
whole run (env stepping, acting, storing, updating), episodes and successes
reached within the same step budget, and the replay memory each holds at
full capacity. Ours runs twice per round, with the update in float32 and in
bfloat16 mixed precision (``DQNConfig.precision``, ``lapctl train --precision
bf16``), and each is compared with SB3 (float32, its only CPU mode): the
bfloat16 passes run on the CPU's AMX / AVX-512 BF16 units where it has them
and buy nothing (or cost) where it does not. Then inference time per frame on
one core (torch threads = 1): the median of ``DQNController.act`` over single
frames, without and with ``info["q"]`` (the blocked-action mask and loop
avoidance then run too). Acting is always float32.

What makes ours faster, with the same arithmetic: channels-last convolutions
(SB3 feeds NCHW float tensors), uint8 frames stored once and normalised inside
the network and max-pooling without argmax indices where no gradient is needed
(:mod:`lapctl.policies.dqn.network`).

``--algorithms improved`` runs ours at its best instead: the ``improved``
preset's learning rules (Double DQN, 3-step returns, Adam at 5e-4, discount
0.95, the ground-truth feature head) on SB3's schedule and budget, so that the
work per step (the network, batch 64, an update every 5 steps, the buffer, a
constant ε = 0.1) stays the same and only how an update learns differs. Double
DQN costs one more pass of the online network over the next frames per update.
``--algorithms sb3,improved`` runs both.

Early Q-learning varies a lot from seed to seed, so ``--seeds 0,1,2,3`` runs
every agent on each seed (alternating agents seed by seed); success at equal
steps is then the sum over the seeds, and steps/s is each agent's total steps
over its total time.

Usage::

    .venv/bin/python benchmarks/perf_dqn.py --steps 2000 --threads 2
    .venv/bin/python benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 0,1,2,3 --precision bf16
    .venv/bin/python benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 0,1,2,3,4,5,6,7 \
        --algorithms improved --precision fp32,bf16

Results go to ``benchmarks/results/perf_dqn.json`` and ``.md`` (``--out`` is the path stem).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np
import torch
from _common import (
    RESULTS,
    choices,
    main_guard,
    md_table,
    page_head,
    provenance,
    time_acts,
    write_record,
)
from torch import nn

import lapctl  # noqa: F401  (registers the envs)
from lapctl.kinematics import LaparoscopeArm
from lapctl.policies.dqn.checkpoint import save_model
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.multiseed import parse_seeds
from lapctl.policies.dqn.network import TRUNK_CHANNELS, QMoveNetwork
from lapctl.policies.dqn.policy import DQNController
from lapctl.policies.dqn.trainer import Trainer, read_log


def _table1_extractor():
    """The Table 1 trunk as an SB3 features extractor (SB3 imported only when it runs)."""
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class Extractor(BaseFeaturesExtractor):
        def __init__(self, observation_space, features_dim: int = 1024) -> None:
            super().__init__(observation_space, features_dim)
            layers: list[nn.Module] = []
            c = observation_space.shape[0]  # SB3 transposes images to channels-first
            for out in TRUNK_CHANNELS:
                layers += [nn.Conv2d(c, out, 3, padding=1), nn.MaxPool2d(2), nn.ReLU()]
                c = out
            self.cnn = nn.Sequential(*layers, nn.Flatten())

        def forward(self, obs):
            return self.cnn(obs)

    return Extractor


def make_env(max_steps: int | None):
    kwargs = {"scenario": "A", "image_size": 128, "action_mode": "discrete"}
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
    return gymnasium.make("lapctl/LapRecover-v0", **kwargs)


def paper_config(max_steps: int | None, precision: str = "fp32") -> DQNConfig:
    """The paper's schedule with SB3's DQN loss, warm-up and no move head: SB3's algorithm.

    SB3's DQN always uses the Huber loss and clips the gradient norm at 10 by
    default; the paper's preset uses the squared error without clipping, and
    trains the move head. So that "success at equal steps" compares the same
    algorithm, ours takes SB3's loss and clipping, acts at random until learning
    starts as SB3 does (``random_warmup``), and leaves the move head out
    (``move_loss_weight=0``, which also skips the online pass over the next
    frames that only the move head needs).
    """
    return DQNConfig.from_preset(
        "paper",
        episodes=10**6,
        max_steps=max_steps,
        precision=precision,
        loss="huber",
        max_grad_norm=10.0,
        move_loss_weight=0.0,
        random_warmup=True,
    )


def improved_config(max_steps: int | None, precision: str = "fp32") -> DQNConfig:
    """The ``improved`` preset's learning rules on the paper's schedule: ours at its best.

    The work per step stays SB3's (the network, batch 64, an update every 5 steps,
    the target copied every 200 updates, the 20 000-transition buffer, learning from
    step 200 after random actions, a constant ε = 0.1, no move head), so steps/s
    and success at equal steps compare like with like. What changes is how an update
    learns, as in ``improved``: Double DQN, 3-step returns, Adam at 5e-4, discount
    0.95 and the trunk's ground-truth feature head (``feature_loss_weight=1``).
    """
    improved = DQNConfig.from_preset("improved")
    return paper_config(max_steps, precision).with_overrides(
        preset="custom",
        optimizer=improved.optimizer,
        learning_rate=improved.learning_rate,
        gamma=improved.gamma,
        double_dqn=improved.double_dqn,
        n_step=improved.n_step,
        feature_loss_weight=improved.feature_loss_weight,
    )


#: lapctl's algorithms, each run on SB3's schedule: SB3's own, and the improved rules.
ALGORITHMS = {"sb3": paper_config, "improved": improved_config}


def run_ours(steps: int, seed: int, max_steps: int | None, precision: str, algorithm: str) -> dict:
    cfg = ALGORITHMS[algorithm](max_steps, precision)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(
            cfg, Path(tmp) / "run", seed=seed, env_factory=lambda s: make_env(max_steps)
        )
        t0 = time.perf_counter()
        result = trainer.train(max_total_steps=steps)
        wall = time.perf_counter() - t0
        log = read_log(Path(tmp) / "run" / "log.csv")
        return {
            "precision": precision,
            "algorithm": algorithm,
            "steps": result.total_steps,
            "episodes": result.episodes,
            "successes": sum(int(r["success"]) for r in log),
            "updates": result.updates,
            "wall_s": wall,
            "steps_per_s": result.total_steps / wall,
            "replay_nbytes": trainer.buffer.nbytes,
        }


def run_sb3(steps: int, seed: int, max_steps: int | None) -> dict:
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    class Count(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.episodes = 0
            self.successes = 0

        def _on_step(self) -> bool:
            for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
                if done:
                    self.episodes += 1
                    self.successes += int(bool(info.get("success", False)))
            return True

    env = make_env(max_steps)
    model = DQN(
        "CnnPolicy",
        env,
        learning_rate=0.002,
        buffer_size=20000,
        learning_starts=200,
        batch_size=64,
        gamma=0.9,
        train_freq=5,
        gradient_steps=1,
        target_update_interval=200 * 5,  # SB3 counts env steps: 200 updates x 5 steps
        exploration_fraction=1e-9,
        exploration_initial_eps=0.1,
        exploration_final_eps=0.1,
        policy_kwargs={
            "features_extractor_class": _table1_extractor(),
            "features_extractor_kwargs": {"features_dim": 1024},
            "net_arch": [256],
            "optimizer_class": torch.optim.RMSprop,
        },
        seed=seed,
        device="cpu",
        verbose=0,
    )
    count = Count()
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=count)
    wall = time.perf_counter() - t0
    rb = model.replay_buffer
    nbytes = rb.observations.nbytes + (
        rb.next_observations.nbytes if rb.next_observations is not None else 0
    )
    env.close()
    return {
        "steps": steps,
        "episodes": count.episodes,
        "successes": count.successes,
        "updates": int(model._n_updates),
        "wall_s": wall,
        "steps_per_s": steps / wall,
        "replay_nbytes": int(nbytes),
        "params": int(sum(p.numel() for p in model.q_net.parameters())),
    }


def inference(repeats: int) -> dict:
    """``DQNController.act`` on one thread over 16 random frames, plain and with the rules."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        path = save_model(Path(tmp) / "m.safetensors", QMoveNetwork())
        policy = DQNController(path, num_threads=1)
    frames = np.random.default_rng(0).integers(0, 256, (16, 128, 128, 3), dtype=np.uint8)
    home = LaparoscopeArm().home()
    # with_rules: info["q"] given, as an env loop does, so that blocked-action masking and loop
    # avoidance run too
    timed = time_acts({"act": policy}, [(f, home) for f in frames], repeats)["act"]
    return {"threads": 1, "repeats": repeats, **timed}


SB3 = "SB3 (fp32)"


def run(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per agent")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for training")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--seeds",
        default=None,
        help="comma-separated seeds, each run by every agent (default: --seed alone); "
        "success at equal steps is then summed over the seeds",
    )
    parser.add_argument("--max-steps", type=int, default=None, help="episode step limit")
    parser.add_argument("--inference-repeats", type=int, default=500)
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument(
        "--precision",
        default="fp32,bf16",
        help="lapctl's update precisions to run, comma-separated (default: fp32,bf16)",
    )
    parser.add_argument(
        "--algorithms",
        default="sb3",
        help="lapctl's learning rules to run on SB3's schedule, comma-separated: sb3 (SB3's "
        "algorithm, the default) and/or improved (the improved preset's rules)",
    )
    parser.add_argument("--repeats", type=int, default=1, help="alternating runs of each agent")
    parser.add_argument("--out", default=str(RESULTS / "perf_dqn"), help="path stem")
    args = parser.parse_args(argv)
    precisions = choices(args.precision, "--precision", ("fp32", "bf16"))
    algorithms = choices(args.algorithms, "--algorithms", tuple(ALGORITHMS))
    seeds = parse_seeds(args.seeds) if args.seeds else [args.seed]
    # one agent of ours per (algorithm, precision), then SB3's, each a function of the seed
    agents = {
        f"lapctl ({p})" if a == "sb3" else f"lapctl {a} ({p})": (
            lambda seed, a=a, p=p: run_ours(args.steps, seed, args.max_steps, p, a)
        )
        for a in algorithms
        for p in precisions
    }
    if not args.skip_sb3:
        agents[SB3] = lambda seed: run_sb3(args.steps, seed, args.max_steps)
    runs: dict[str, list[dict]] = {name: [] for name in agents}
    for rep in range(args.repeats):  # alternate, so that machine load hits all alike
        for seed in seeds:
            for name, agent in agents.items():
                torch.set_num_threads(args.threads)
                r = {**agent(seed), "seed": seed}
                runs[name].append(r)
                print(
                    f"[{rep}] seed {seed} {name}: {r['steps_per_s']:.1f} steps/s ({r['steps']} "
                    f"steps, {r['updates']} updates, {r['episodes']} episodes, "
                    f"{r['successes']} successes)",
                    flush=True,
                )
    # steps/s over all runs of an agent (all seeds, all repeats): total steps / total time
    totals = {}
    for name, rs in runs.items():
        t = {k: sum(r[k] for r in rs) for k in ("steps", "wall_s", "episodes", "successes")}
        totals[name] = {"runs": len(rs), **t, "steps_per_s": t["steps"] / t["wall_s"]}
    speedups = {
        name: t["steps_per_s"] / totals[SB3]["steps_per_s"]
        for name, t in totals.items()
        if SB3 in totals and name != SB3
    }
    inf = inference(args.inference_repeats)
    record = {
        **provenance(torch=torch.__version__, cpu_threads=args.threads),
        "seeds": seeds,
        "algorithms": algorithms,
        "runs": runs,
        "totals": totals,
        "speedup": speedups,
        "inference": inf,
    }
    mib = 2**20
    threads = f"torch {torch.__version__}", f"{args.threads} training thread(s)"
    lines = [
        page_head("DQN performance", record, *threads)
        + "Every run (the agents alternate seed by seed, so machine load hits all alike):",
        "",
        md_table(
            "agent | seed | steps/s | steps | updates | episodes | successes | replay memory (MiB)",
            (
                f"{name} | {r['seed']} | {r['steps_per_s']:.1f} | {r['steps']} | {r['updates']} | "
                f"{r['episodes']} | {r['successes']} | {r['replay_nbytes'] / mib:.0f}"
                for name, rs in runs.items()
                for r in rs
            ),
        ),
        f"Totals over {len(seeds)} seed(s) x {args.repeats} repeat(s):",
        "",
        md_table(
            "agent | steps/s (total steps / total time) | episodes | successes | success rate",
            (
                f"{name} | {t['steps_per_s']:.1f} | {t['episodes']} | {t['successes']} | "
                f"{100 * t['successes'] / max(t['episodes'], 1):.1f} %"
                for name, t in totals.items()
            ),
        ),
        *(
            f"Speed-up, {name} / SB3 (steps/s over all runs): {x:.2f}x  "
            for name, x in speedups.items()
        ),
        "",
        f"Inference (1 thread, `DQNController.act`, {inf['repeats']} frames): median "
        f"{inf['plain']['median_ms']:.3f} ms, p90 {inf['plain']['p90_ms']:.3f} ms; with `info['q']` "
        f"(blocked-action masking and loop avoidance): median "
        f"{inf['with_rules']['median_ms']:.3f} ms, p90 {inf['with_rules']['p90_ms']:.3f} ms",
    ]
    write_record(args.out, record, "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
