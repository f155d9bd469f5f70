"""Shared CLI plumbing: one-line errors (exit 2 for bad input, ours and click's; exit 3 for environment faults; 130 for
Ctrl-C, 143 for SIGTERM), quiet third-party logging, a Rich console."""

from __future__ import annotations

import functools
import signal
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

from eqrl_offline.errors import EXIT_BAD_INPUT, EXIT_FAULT, EqrlError, EqrlFault, fault_from_oserror
from eqrl_offline.numerics import numerics_mode
from eqrl_offline.quiet import quiet_libraries
from eqrl_offline.sampler.policy_folder import trusting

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


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``with`` block unwinds (temporaries removed) as for Ctrl-C."""


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise Terminated()


def handles_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn :class:`EqrlError` into one line on stderr and exit code 2, :class:`EqrlFault` and an ``OSError`` (disk
    full, permission denied, a file gone mid-read) into one line and exit code 3; Ctrl-C into exit 130 and SIGTERM into
    143, both after the temporaries of what was being written are removed."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        quiet_libraries()
        try:
            previous = signal.signal(signal.SIGTERM, _on_sigterm)
        except ValueError:  # not the main thread (a test's runner): SIGTERM keeps its handler
            previous = None
        verb = fn.__name__.removesuffix("_cmd").replace("_", "-")
        try:
            # --numerics (else EQRL_NUMERICS) before any matrix product, and --trust-remote-code: for this run only
            with numerics_mode(kwargs.get("numerics")), trusting(bool(kwargs.get("trust_remote_code", False))):
                return fn(*args, **kwargs)
        except EqrlFault as e:
            fail(escape(_one_line(str(e))), EXIT_FAULT)
        except EqrlError as e:
            fail(escape(_one_line(str(e))), EXIT_BAD_INPUT)
        except OSError as e:
            fail(escape(_one_line(str(fault_from_oserror(e, f"eqrl {verb}")))), EXIT_FAULT)
        except KeyboardInterrupt:
            console.print("interrupted", style="yellow")
            sys.exit(130)
        except Terminated:
            console.print("terminated", style="yellow")
            sys.exit(143)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)

    return wrapper


class _Progress(Progress):
    """A bar that leaves no line behind when the block fails: the error is then the only line."""

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self.live.transient = True
        return super().__exit__(exc_type, exc, tb)


def progress() -> Progress:
    return _Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
