"""Per-cell metrics from episode results (the fields of ``results.json``)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from lapctl.evaluation.cells import Cell
from lapctl.evaluation.episode import EpisodeResult
from lapctl.evaluation.statistics import wilson_interval

__all__ = ["CellResult", "summarise"]


def _finite_median(values: list[float]) -> float:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else float("nan")


def _measured_mean(values: list[float | None]) -> float:
    a = [v for v in values if v is not None]
    return float(np.mean(a)) if a else float("nan")


def _measured_max(values: list[float | None]) -> float:
    a = [v for v in values if v is not None]
    return float(max(a)) if a else float("nan")


def _measured_min(values: list[float | None]) -> float:
    a = [v for v in values if v is not None]
    return float(min(a)) if a else float("nan")


@dataclass(frozen=True)
class CellResult:
    """Metrics of one cell.

    ``center_error_px`` and ``size_error`` are medians over the episodes of
    the per-episode values (final for recovery, mean over the steps for
    tracking; see :class:`~lapctl.evaluation.episode.EpisodeResult`);
    ``mean_steps`` counts all episodes; ``step_ms`` is the controller's compute
    time per step (median over episodes), ``env_step_ms`` the simulator's;
    ``camera_moves_per_min``, ``camera_path_m`` and ``time_in_view`` are means
    over the episodes that measured them (NaN if none did: an older journal);
    ``max_horizon_error_deg`` the largest of the episodes' (NaN where none measured it).
    """

    controller: str
    task: str
    scenario: str
    trajectory: str
    episodes: int
    successes: int
    success_rate: float
    ci95: list[float]
    mean_steps: float
    center_error_px: float
    size_error: float
    time_in_tolerance: float
    camera_moves: float
    joint_travel_rad: float
    joint_travel_m: float
    max_rcm_error_m: float
    limit_violations: int
    min_clearance_tissue_m: float
    step_ms: float
    env_step_ms: float
    image_size: int
    sample_trace_xy: list[list[float]] = field(default_factory=list)
    episode_success: list[bool] = field(default_factory=list)
    episode_center_error_px: list[float] = field(default_factory=list)
    camera_moves_per_min: float = float("nan")
    camera_path_m: float = float("nan")
    time_in_view: float = float("nan")
    max_horizon_error_deg: float = float("nan")
    #: The largest of the episodes' mean ``info["rcm_error"]`` over their steps.
    mean_rcm_error_m: float = float("nan")
    #: A serial arm's least capsule-to-tissue and link-to-link coal distances (NaN on lapctl-8).
    min_clearance_arm_tissue_m: float = float("nan")
    min_clearance_self_m: float = float("nan")
    #: The cell's env options off their defaults (:attr:`~lapctl.evaluation.cells.Cell.env_options`).
    env_options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (non-finite numbers become ``None``)."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not np.isfinite(v):
                d[k] = None
        d["episode_center_error_px"] = [
            x if np.isfinite(x) else None for x in self.episode_center_error_px
        ]
        return d


def summarise(cell: Cell, results: list[EpisodeResult], image_size: int) -> CellResult:
    """Aggregate one cell's episodes."""
    n = len(results)
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, n)
    trace = next((r.trace_xy for r in results if r.trace_xy), ())
    return CellResult(
        env_options=cell.env_options,
        controller=cell.controller,
        task=cell.task,
        scenario=cell.scenario,
        trajectory=cell.trajectory,
        episodes=n,
        successes=k,
        success_rate=k / n,
        ci95=[lo, hi],
        mean_steps=float(np.mean([r.steps for r in results])),
        center_error_px=_finite_median([r.center_error_px for r in results]),
        size_error=_finite_median([r.size_error for r in results]),
        time_in_tolerance=float(np.mean([r.time_in_tolerance for r in results])),
        camera_moves=float(np.mean([r.camera_moves for r in results])),
        joint_travel_rad=float(np.mean([r.joint_travel_rad for r in results])),
        joint_travel_m=float(np.mean([r.joint_travel_m for r in results])),
        max_rcm_error_m=float(max(r.max_rcm_error_m for r in results)),
        mean_rcm_error_m=max(
            (r.mean_rcm_error_m for r in results if r.mean_rcm_error_m is not None),
            default=float("nan"),
        ),
        limit_violations=int(sum(r.limit_violations for r in results)),
        min_clearance_tissue_m=float(min(r.min_clearance_tissue_m for r in results)),
        step_ms=float(np.median([r.policy_ms for r in results])),
        env_step_ms=float(np.median([r.step_ms for r in results])),
        image_size=image_size,
        sample_trace_xy=[list(p) for p in trace],
        episode_success=[r.success for r in results],
        episode_center_error_px=[float(r.center_error_px) for r in results],
        camera_moves_per_min=_measured_mean([r.camera_moves_per_min for r in results]),
        camera_path_m=_measured_mean([r.camera_path_m for r in results]),
        time_in_view=_measured_mean([r.time_in_view for r in results]),
        max_horizon_error_deg=_measured_max([r.max_horizon_error_deg for r in results]),
        min_clearance_arm_tissue_m=_measured_min([r.min_clearance_arm_tissue_m for r in results]),
        min_clearance_self_m=_measured_min([r.min_clearance_self_m for r in results]),
    )
