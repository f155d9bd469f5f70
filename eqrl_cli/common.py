"""Shared CLI plumbing: one-line errors with exit code 2 (ours and click's), quiet third-party logging, a Rich console."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from typer.core import TyperGroup

from eqrl_offline.errors import EqrlError
from eqrl_offline.quiet import quiet_libraries

# Typer >= 0.20 vendors click; its exceptions are the ones raised, whichever module holds them.
UsageError = typer.BadParameter.__mro__[1]

console = Console(stderr=True)
out = Console()


def fail(msg: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {msg}", highlight=False, soft_wrap=True, markup=True)
    raise typer.Exit(code)


def _one_line(msg: str) -> str:
    return " ".join(msg.split())


class OneLineErrors(TyperGroup):
    """Click's usage errors (a bad number, an unknown choice, a missing option) as one line and exit 2, like ours."""

    def main(self, *args: Any, **kwargs: Any) -> Any:
        standalone = kwargs.pop("standalone_mode", True)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except UsageError as e:
            if type(e).__name__ == "NoArgsIsHelpError":  # bare 'eqrl' / 'eqrl viz': the help, as it is
                console.print(e.format_message(), highlight=False, markup=False)
                if standalone:
                    sys.exit(2)
                raise
            msg = e.format_message()
            param = getattr(e, "param", None)
            if param is not None and getattr(param, "opts", None) and param.opts[0] not in msg:
                msg = f"{param.opts[0]}: {msg}"
            console.print(f"[bold red]error:[/] {escape(_one_line(msg))}", highlight=False, soft_wrap=True)
            if standalone:
                sys.exit(2)
            raise
        except typer.Abort:
            console.print("interrupted", style="yellow")
            sys.exit(130)
        if standalone:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv


def handles_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn :class:`EqrlError` into one line on stderr and exit code 2; Ctrl-C into exit 130."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        quiet_libraries()
        try:
            return fn(*args, **kwargs)
        except EqrlError as e:
            fail(escape(_one_line(str(e))))
        except KeyboardInterrupt:
            console.print("interrupted", style="yellow")
            sys.exit(130)

    return wrapper


def progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
