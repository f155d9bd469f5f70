"""Names shared across subpackages: a task's short name in report files."""

from __future__ import annotations


def task_slug(task: str) -> str:
    """A task's short name in report file names: ``"peg-insert-side-v3"`` -> ``"peg-insert-side"``."""
    return task.removesuffix("-v3")
