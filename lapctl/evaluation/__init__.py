"""Evaluation: the episode runner, per-cell metrics, statistics, local and Ray back-ends.

>>> from lapctl.evaluation import wilson_interval
>>> [round(v, 3) for v in wilson_interval(9, 10)]
[0.596, 0.982]
"""

from lapctl.evaluation.cells import Cell, episode_seeds, make_cells
from lapctl.evaluation.episode import EpisodeResult, run_episode
from lapctl.evaluation.statistics import wilson_interval
from lapctl.evaluation.summary import CellResult, summarise

__all__ = [
    "Cell",
    "make_cells",
    "episode_seeds",
    "EpisodeResult",
    "run_episode",
    "CellResult",
    "summarise",
    "wilson_interval",
]
