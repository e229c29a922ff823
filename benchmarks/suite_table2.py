"""The paper's Table 2: tracking success per trajectory and scenario, every controller.

The paper runs 500 tracking tests per trajectory (random, line, curve) in
each scenario and counts a test as a success when the instrument is always
in the correct position (100 % everywhere). This script plays the tracking
task (``lapctl/LapTrack-v0``) for every controller of
:data:`lapctl.evaluation.controllers.CONTROLLERS` (the DQN only when its
model exists, or with ``--dqn-model`` / ``--dqn-models``), with the same
episode seeds for every controller, and records beside the success rate and
its Wilson interval the time within tolerance, mean centring and size error,
camera moves, joint travel and compute per step.

Usage (the paper's counts are the default)::

    .venv/bin/python benchmarks/suite_table2.py
    .venv/bin/python benchmarks/suite_table2.py --track-episodes 50 --workers 2

Writes ``results.json``, ``results.csv``, ``results.md``, ``meta.json``,
``suite.json``, ``suite.md`` and the plots to ``benchmarks/results/suite_table2/``
(or ``--out``), with the command, the commit and the machine.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from suite_common import add_common_arguments, main_guard, names, run_suite

NAME = "suite_table2"
#: The paper's count: 500 tracking tests per trajectory per scenario.
PAPER_EPISODES = 500


def run(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments and run the suite."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--track-episodes",
        type=int,
        default=PAPER_EPISODES,
        help=f"tracking episodes per controller, trajectory and scenario (default {PAPER_EPISODES})",
    )
    p.add_argument(
        "--trajectories",
        type=names,
        default=["random", "line", "curve"],
        help="default random,line,curve",
    )
    add_common_arguments(p, NAME)
    args = p.parse_args(argv)
    run_suite(NAME, args, "track", args.trajectories, args.track_episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
