"""One error type for bad input: it names the file (or flag) and the problem, and the CLI prints it as one line."""

from __future__ import annotations

from pathlib import Path


class EqrlError(Exception):
    """Bad input. ``where`` is a file path or a flag name; ``what`` says what is wrong and what was expected."""

    def __init__(self, where: str | Path, what: str):
        self.where = str(where)
        self.what = what
        super().__init__(f"{self.where}: {what}")

    def __reduce__(self):  # rebuilt from both fields when it crosses a process boundary (a worker's error)
        return (EqrlError, (self.where, self.what))
