"""The command line's error policy: input the user can fix is one line on stderr and exit code 2;
anything else is a bug, reported as such with exit code 1 (the traceback with `--debug`)."""
from __future__ import annotations

import functools
import os
from typing import Callable, TypeVar

import click
import typer

from chadet_core.errors import ChadetError

F = TypeVar("F", bound=Callable)

EXIT_BUG = 1
EXIT_BAD_INPUT = 2
#: Set (to anything but 0) by `chadet-viz --debug`, or by the user: bugs show their traceback.
DEBUG_ENV = "CHADET_DEBUG"


def debug_enabled() -> bool:
    return os.environ.get(DEBUG_ENV, "0") not in ("", "0")


def fail(message: str) -> typer.Exit:
    """Print `Error: message` to stderr; raise the returned exception to exit with code 2."""
    typer.secho(f"Error: {message}", fg=typer.colors.RED, err=True)
    return typer.Exit(code=EXIT_BAD_INPUT)


def describe(exc: BaseException) -> str:
    """The one line for an error: an OSError with a file reads `FILE: cause` (not `[Errno 28] ...`)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def user_errors(fn: F) -> F:
    """Decorator for commands. A `ChadetError` (bad input: `UserInputError`, `DataError`, ...) or
    an `OSError` (a file that exists, a full disk, no permission) becomes `fail(...)`; any other
    exception is a bug: one line saying so and exit code 1, or the traceback when debugging."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (typer.Exit, typer.Abort, click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except (ChadetError, OSError) as exc:
            if debug_enabled():
                raise
            raise fail(describe(exc)) from exc
        except Exception as exc:
            if debug_enabled():
                raise
            typer.secho(f"Internal error: {type(exc).__name__}: {exc}", fg=typer.colors.RED, err=True)
            typer.secho(f"This is a bug in chadet-viz, not a problem with your input: run again with --debug "
                        f"(or {DEBUG_ENV}=1) for the traceback, and please report it.", err=True)
            raise typer.Exit(code=EXIT_BUG) from exc

    return wrapper  # type: ignore[return-value]
