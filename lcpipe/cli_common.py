"""What every ``lcpipe`` sub-app shares: the stderr console and the ``user_errors`` decorator.

Library code raises :class:`~lcpipe.errors.LcpipeError` subclasses with one-line messages; the
command line is the only place that turns them into ``error: ...`` on stderr and a non-zero exit.
(Kept apart from ``cli.py`` so sub-apps such as ``cli_dataset.py`` can import it without a
circular import.)
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from lcpipe.errors import LcpipeError

# Piped or captured output gets wide lines rather than tables cut to 80 columns.
console = Console(stderr=True, width=None if sys.stderr.isatty() else 250)
out_console = Console(width=None if sys.stdout.isatty() else 250)

F = TypeVar("F", bound=Callable[..., Any])


def user_errors(fn: F) -> F:
    """Turn library errors into a one-line message and exit code 1 (130 for a Ctrl-C)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except LcpipeError as exc:
            console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            console.print("[bold red]interrupted[/]")
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


__all__ = ["console", "out_console", "user_errors"]
