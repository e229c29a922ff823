"""Compare controllers programmatically, as ``lapctl bench`` does, on a tiny budget.

Run with ``python examples/compare_controllers.py``. It builds the benchmark
cells, splits their episodes into batches with seeds derived from one seed,
plays them in this process, aggregates each cell and prints the Markdown table
of ``lapctl bench``.
"""

from lapctl.evaluation import make_cells, summarise
from lapctl.evaluation.report import markdown_table
from lapctl.evaluation.runner import make_batches, run_cells

EPISODES = 3
SEED = 0


def main() -> None:
    """Play ``EPISODES`` recovery episodes per controller in scenario A and print the table."""
    cells = make_cells(
        controllers=["random", "ibvs", "ibvs-discrete"],
        tasks=["recover"],
        scenarios=["A"],
        trajectories=[],
    )
    batches = make_batches(
        cells,
        episodes_of=lambda cell: EPISODES,
        seed=SEED,
        batch_size=EPISODES,
        dqn_model=None,
        image_size=128,
    )
    # workers=1 plays the batches in this process; backend="ray" or workers>1
    # give the same numbers, since every batch carries its own seeds.
    per_batch = run_cells(batches, backend="local", workers=1)
    results = {cell: [] for cell in cells}
    for batch, episodes in zip(batches, per_batch, strict=True):
        results[batch.cell].extend(episodes)
    summaries = [summarise(cell, results[cell], image_size=128) for cell in cells]
    print(markdown_table(summaries))
    for s in summaries:
        print(
            f"{s.controller}: {s.successes}/{s.episodes} successes, mean steps {s.mean_steps:.1f}"
        )


if __name__ == "__main__":
    main()
