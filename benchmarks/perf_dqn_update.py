"""Cost of one DQN update on this CPU: batch size, torch threads, memory layout.

One ``DQNAgent.update`` (Double DQN target, n-step batch, forward + backward
of the Table 1 network with both heads) on a replay buffer of random frames,
timed after warm-up; the median over ``--repeats``. The numbers behind the
``improved`` preset's choice of batch 32 every 4 steps.

Usage::

    .venv/bin/python benchmarks/perf_dqn_update.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch
from _common import md_table, page_head, provenance, write_record

from lapctl.policies.dqn.agent import DQNAgent
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.replay import ReplayBuffer


def _time_updates(batch: int, threads: int, channels_last: bool, repeats: int) -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = DQNConfig.from_preset("improved", batch_size=batch)
    agent = DQNAgent(cfg, "cpu")
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    agent.online.to(memory_format=fmt)  # type: ignore[call-overload]
    agent.target.to(memory_format=fmt)  # type: ignore[call-overload]
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(600, (128, 128, 3))
    rb.start_episode(rng.integers(0, 255, (128, 128, 3), dtype=np.uint8), 1)
    for _ in range(500):
        rb.add(
            int(rng.integers(6)),
            -0.5,
            rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
            False,
            False,
            1,
        )
    ts = []
    for i in range(repeats + 3):
        b = rb.sample(batch, rng, cfg.n_step, cfg.gamma)
        t0 = time.perf_counter()
        agent.update(b)
        if i >= 3:
            ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default="benchmarks/results/perf_dqn_update")
    args = ap.parse_args()
    rows = []
    for layout in (True, False):
        for threads in (1, 2):
            for batch in (32, 64):
                s = _time_updates(batch, threads, layout, args.repeats)
                rows.append(
                    {"batch": batch, "threads": threads, "channels_last": layout, "update_s": s}
                )
                print(rows[-1], flush=True)
    meta = {
        **provenance(torch=torch.__version__),
        "load_avg_1m": os.getloadavg()[0],
        "date": time.strftime("%Y-%m-%d"),
    }
    more = f"load average {meta['load_avg_1m']:.1f}", f"torch {torch.__version__}", meta["date"]
    page = page_head("DQN update cost", meta, *more) + md_table(
        "layout | torch threads | batch | update (s, median)",
        (
            f"{'channels_last' if r['channels_last'] else 'NCHW'} | {r['threads']} | "
            f"{r['batch']} | {r['update_s']:.3f}"
            for r in rows
        ),
    )
    write_record(Path(args.out) / "perf_dqn_update", {"meta": meta, "rows": rows}, page)


if __name__ == "__main__":
    main()
