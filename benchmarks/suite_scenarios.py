"""The paper's scenario table: recovery success in scenarios A, B and C, every controller.

The paper tests its DQN 5000 times per scenario from random instrument
positions and sizes (A: 99.88 %, B: 99.78 %, C: 100 %). This script plays
the same recovery task (``lapctl/LapRecover-v0``) for every controller of
:data:`lapctl.evaluation.controllers.CONTROLLERS` that runs it (the DQN only
when its model exists, or with ``--dqn-model`` / ``--dqn-models``), with the
same episode seeds for every controller, and records beside the success
rate and its Wilson interval what the paper could not compare: steps to
success, final centring and size error, camera moves, joint travel and
compute per step.

Usage (the paper's counts are the default)::

    .venv/bin/python benchmarks/suite_scenarios.py
    .venv/bin/python benchmarks/suite_scenarios.py --episodes 200 --workers 2
    .venv/bin/python benchmarks/suite_scenarios.py \\
        --dqn-models paper=runs/paper/seed_1/model.safetensors,improved=runs/improved/seed_1/model.safetensors

Writes ``results.json``, ``results.csv``, ``results.md``, ``meta.json``,
``suite.json``, ``suite.md`` and the plots to ``benchmarks/results/suite_scenarios/``
(or ``--out``), with the command, the commit and the machine.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from suite_common import add_common_arguments, main_guard, run_suite

NAME = "suite_scenarios"
#: The paper's count: 5000 recovery tests per scenario.
PAPER_EPISODES = 5000


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments and run the suite."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--episodes",
        type=int,
        default=PAPER_EPISODES,
        help=f"recovery episodes per controller and scenario (default {PAPER_EPISODES})",
    )
    add_common_arguments(p, NAME)
    args = p.parse_args(argv)
    run_suite(NAME, args, "recover", [], args.episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
