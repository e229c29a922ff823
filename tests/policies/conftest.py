"""Shared helpers of the policy tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from lapctl.cli import main


@pytest.fixture
def tiny_train() -> Callable[..., int]:
    """``lapctl train`` for 2 episodes of 5 steps at 32 px with ``extra`` options; its exit code."""

    def run(out: Path, *extra: str) -> int:
        small = ["image_size=32", "learning_starts=4", "batch_size=4"]
        sets = [a for s in small for a in ("--set", s)]
        return main(
            ["train", "--preset", "improved", *extra, *sets, "--episodes", "2", "--max-steps",
             "5", "--seed", "3", "--threads", "1", "--no-progress", "--out", str(out)]
        )  # fmt: skip

    return run
