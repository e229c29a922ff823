"""Multi-seed training: one ordinary run folder per seed, trained in parallel.

``train_seeds(config, "runs/improved", [1, 2, 3])`` trains ``seed_1/`` … ``seed_3/``
on :func:`lapctl.evaluation.backends.run_tasks`, then writes ``curves.png`` and
``summary.json`` beside them. Every worker trains with the same thread count, so a
seed gives the same run on any back-end (on Ray, ``out_dir`` must be shared). The
parent folder is locked for the whole call. This module imports neither torch nor ray.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from lapctl import _provenance
from lapctl._files import atomic_write_text, locked_folder
from lapctl._validation import check_int, check_seed
from lapctl.errors import CheckpointError, ConfigurationError, MissingDependencyError
from lapctl.evaluation.backends import BACKENDS, run_tasks
from lapctl.policies.dqn.config import DQNConfig

__all__ = [
    "BACKENDS",
    "SeedJob",
    "SeedRun",
    "MultiSeedResult",
    "MAX_SEEDS",
    "parse_seeds",
    "seed_dir",
    "train_one_seed",
    "train_seeds",
]


@dataclass(frozen=True)
class SeedJob:
    """What one worker trains: a new run (``config_json``) or, with ``None``, a resumption."""

    seed: int
    out_dir: str
    config_json: str | None
    episodes: int | None = None
    device: str = "cpu"
    num_threads: int = 1
    checkpoint_every: int = 100
    snapshot_every: int = 0
    git_commit: str | None = None


@dataclass(frozen=True)
class SeedRun:
    """The outcome of one seed's run (a row of ``summary.json``; the fields of its ``TrainResult``)."""

    seed: int
    out_dir: str
    episodes: int
    total_steps: int
    updates: int
    success_rate_100: float
    mean_return_100: float
    wall_s: float
    model_path: str


@dataclass(frozen=True)
class MultiSeedResult:
    """All seeds' runs (in the order of the seeds), the wall time and the files written."""

    out_dir: Path
    runs: tuple[SeedRun, ...]
    wall_s: float
    curves_path: Path | None
    summary_path: Path


#: The most seeds one ``--seeds`` may name: each is a whole training run.
MAX_SEEDS = 1000


def parse_seeds(text: str) -> list[int]:
    """Parse ``"1,2,3"`` or a range ``"1-5"`` (or a mix) into distinct seeds, at most MAX_SEEDS.

    >>> parse_seeds("1,2,3"), parse_seeds("0, 4-6")
    ([1, 2, 3], [0, 4, 5, 6])
    """
    seeds: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if sep and lo else (int(part), int(part))
        except ValueError as exc:
            raise ConfigurationError(
                f"--seeds takes integers >= 0 such as 1,2,3 or 1-3, got {text!r}"
            ) from exc
        if b < a:
            raise ConfigurationError(f"seed range {part!r} is descending")
        for end in (a, b):  # before a range is built
            check_seed(end, "every seed of --seeds", allow_none=False)
        if len(seeds) + b - a + 1 > MAX_SEEDS:
            raise ConfigurationError(
                f"--seeds names more than {MAX_SEEDS} seeds (one training run each): {text!r:.80}"
            )
        seeds.extend(range(a, b + 1))
    if not seeds:
        raise ConfigurationError(f"--seeds needs at least one seed, got {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ConfigurationError(f"--seeds repeats a seed: {text!r}")
    return seeds


def seed_dir(out_dir: str | os.PathLike[str], seed: int) -> Path:
    """``out_dir/seed_<seed>``."""
    return Path(out_dir) / f"seed_{seed}"


def train_one_seed(job: SeedJob) -> SeedRun:
    """Train (or resume) one seed's run; the function every worker calls."""
    import torch

    from lapctl.policies.dqn.callbacks import CheckpointCallback
    from lapctl.policies.dqn.trainer import Trainer

    os.environ["OMP_NUM_THREADS"] = str(job.num_threads)
    torch.set_num_threads(job.num_threads)
    if job.config_json is None:
        trainer = Trainer.resume(
            job.out_dir, episodes=job.episodes, device=job.device, git_commit=job.git_commit
        )
    else:
        config = DQNConfig.from_json(job.config_json)
        trainer = Trainer(
            config, job.out_dir, seed=job.seed, device=job.device, git_commit=job.git_commit
        )
    result = trainer.train(
        callbacks=[CheckpointCallback(job.checkpoint_every, snapshot_every=job.snapshot_every)]
    )
    return SeedRun(
        seed=job.seed,
        out_dir=str(result.out_dir),
        episodes=result.episodes,
        total_steps=result.total_steps,
        updates=result.updates,
        success_rate_100=result.success_rate_100,
        mean_return_100=result.mean_return_100,
        wall_s=round(result.wall_s, 3),
        model_path=str(result.model_path),
    )


def _check_folders(jobs: Sequence[SeedJob], resume: bool) -> None:
    """Refuse before anything starts: every folder must (not) hold a run."""
    for job in jobs:
        checkpoint = Path(job.out_dir) / "checkpoint.pt"
        folder = checkpoint.parent
        if resume and not checkpoint.is_file():
            raise CheckpointError(f"no checkpoint to resume in {folder} (seed {job.seed})")

        if not resume and checkpoint.exists():
            from lapctl.policies.dqn.checkpoint import run_exists_error

            raise run_exists_error(folder)


def _check_totals(jobs: Sequence[SeedJob]) -> None:
    """Refuse a new total below the episodes any seed has played (under the run's lock)."""
    from lapctl.policies.dqn.checkpoint import check_resume_total, load_training_state

    for job in jobs:
        if job.episodes is not None:
            folder = Path(job.out_dir)
            check_resume_total(load_training_state(folder / "checkpoint.pt"), job.episodes, folder)


def train_seeds(
    config: DQNConfig | None,
    out_dir: str | os.PathLike[str],
    seeds: Sequence[int],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    episodes: int | None = None,
    device: str = "cpu",
    num_threads: int = 1,
    curve_window: int = 100,
    command: str | None = None,
    checkpoint_every: int = 100,
    snapshot_every: int = 0,
    on_seed_done: Callable[[SeedRun], None] | None = None,
) -> MultiSeedResult:
    """Train one run per seed in ``out_dir/seed_<s>/``, in parallel; plot and summarise.

    Args:
        config: The configuration of new runs; ``None`` resumes every seed's folder.
        out_dir: Parent folder of the seed folders (created).
        seeds: Distinct seeds >= 0.
        backend: ``"local"`` or ``"ray"`` (:func:`~lapctl.evaluation.backends.run_tasks`).
        workers: Parallel workers; default ``min(len(seeds), os.cpu_count())``.
        address: A running Ray cluster's address.
        episodes: The new total of every resumed run.
        device: ``"cpu"`` or ``"cuda"``.
        num_threads: torch threads per worker.
        checkpoint_every: Episodes between checkpoints, and ``snapshot_every``
            between snapshots (0: none).
        snapshot_every: See ``checkpoint_every``.
        curve_window: Episodes per point of ``curves.png`` (at most the shortest run).
        command: The command line to record in ``summary.json``.
        on_seed_done: Called in this process with each seed's run as it ends.

    Raises:
        ConfigurationError: Bad arguments; a seed folder that holds a run (new
            runs); a locked folder.
        CheckpointError: A seed folder without a checkpoint (resume).
        MissingDependencyError: ``backend="ray"`` without ray.
    """
    if backend not in BACKENDS:
        raise ConfigurationError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ConfigurationError("an address is only used with the ray backend")
    commit = _provenance.git_commit()  # the code that trains, not HEAD when the seeds end
    seeds = list(seeds)
    if not seeds:
        raise ConfigurationError("train_seeds needs at least one seed")
    seeds = [check_int(s, "seeds", 0) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise ConfigurationError(f"seeds must be distinct, got {seeds}")
    if workers is None:
        workers = max(1, min(len(seeds), os.cpu_count() or 1))
    workers = check_int(workers, "workers", 1)
    num_threads = check_int(num_threads, "num_threads", 1)
    if episodes is not None and config is not None:
        raise ConfigurationError("episodes only applies when resuming (config=None)")
    curve_window = check_int(curve_window, "curve_window", 1)
    from lapctl.policies.dqn.callbacks import CheckpointCallback

    CheckpointCallback(checkpoint_every, snapshot_every=snapshot_every)  # refuse bad values now
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise MissingDependencyError("ray", "ray") from exc

    out = Path(out_dir)
    resume = config is None
    if config is not None:  # recorded in config.json, so a resumed seed keeps it
        config = config.with_overrides(num_threads=num_threads)
    sequential = backend == "local" and workers == 1
    jobs = [
        SeedJob(
            seed=s,
            out_dir=str(seed_dir(out, s)),
            config_json=None if config is None else config.to_json(),
            episodes=episodes,
            device=device,
            num_threads=num_threads,
            checkpoint_every=checkpoint_every,
            snapshot_every=snapshot_every,
            git_commit=commit,
        )
        for s in seeds
    ]
    _check_folders(jobs, resume)  # before a folder is made
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(f"cannot write to --out {out}: {exc}") from exc
    with locked_folder(out):  # the whole call, until summary.json is written
        _check_folders(jobs, resume)  # again: another run may have written before the lock
        if resume:
            _check_totals(jobs)  # every seed's new total, before any seed trains

        def done(index: int, run: SeedRun) -> None:
            if on_seed_done is not None:
                on_seed_done(run)

        t0 = time.perf_counter()
        runs = run_tasks(
            train_one_seed, jobs, backend=backend, workers=workers, address=address, on_result=done
        )
        wall_s = time.perf_counter() - t0

        preset = _preset(runs, config)
        curves_path, window = None, curve_window
        if min(r.episodes for r in runs) >= 1:
            from lapctl.policies.dqn.curves import plot_training_curves

            window = min(curve_window, *(r.episodes for r in runs))
            title = f"{preset or 'DQN'}: {len(runs)} seed(s), {window} episodes per point"
            curves_path = plot_training_curves(
                [r.out_dir for r in runs], out / "curves.png", window, title
            )
        summary_path = out / "summary.json"
        rates = [r.success_rate_100 for r in runs]
        summary = json.dumps(
            {
                "command": command,
                "preset": preset,
                "seeds": seeds,
                "backend": backend,
                "workers": workers,
                "address": address,
                "sequential": sequential,
                "torch_threads_per_worker": num_threads,
                "wall_s": round(wall_s, 3),
                "runs": [asdict(r) for r in runs],
                "success_rate_100": {
                    "mean": statistics.fmean(rates),
                    "std": statistics.pstdev(rates) if len(rates) > 1 else 0.0,
                    "min": min(rates),
                    "max": max(rates),
                },
                "curves": None if curves_path is None else curves_path.name,
                "curve_window": window,
                "git_commit": commit,
                "machine": _provenance.machine_info(),
            },
            indent=2,
            sort_keys=True,
        )
        atomic_write_text(summary_path, summary + "\n")
        return MultiSeedResult(out, tuple(runs), wall_s, curves_path, summary_path)


def _preset(runs: Sequence[SeedRun], config: DQNConfig | None) -> str | None:
    if config is not None:
        return config.preset
    try:
        data = json.loads((Path(runs[0].out_dir) / "config.json").read_text())
        return str(data["config"]["preset"])
    except (OSError, KeyError, TypeError, ValueError):
        return None
