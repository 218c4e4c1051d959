"""Turn expected failures into one line on stderr and a non-zero exit, never a traceback."""
from __future__ import annotations

import functools
from typing import Callable, TypeVar

import typer

from chadet_core.errors import ChadetError

F = TypeVar("F", bound=Callable)

EXIT_BAD_INPUT = 2


def fail(message: str) -> typer.Exit:
    """Print `Error: message` to stderr; raise the returned exception to exit with code 2."""
    typer.secho(f"Error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


def user_errors(fn: F) -> F:
    """Decorator for commands: ChadetError / ValueError / OSError become `fail(...)`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (ChadetError, ValueError, FileNotFoundError, PermissionError, IsADirectoryError) as exc:
            raise fail(str(exc)) from None

    return wrapper  # type: ignore[return-value]
