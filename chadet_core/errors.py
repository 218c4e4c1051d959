"""Exceptions that reach the user as one clear line.

Everything the user can fix (an option, a file, a value) raises a `UserInputError` (a
`ValueError`, so library callers may catch either); the command line turns it into one line and
exit code 2. Any other exception is a bug: exit code 1, with the traceback under `--debug`.
"""


class ChadetError(Exception):
    """Base class: every message names the offending input and what was expected."""


class UserInputError(ChadetError, ValueError):
    """An option, argument or value the user gave is invalid."""


class DataError(UserInputError):
    """A dataset file or folder is missing, corrupt or not in the expected format."""


class CheckpointError(UserInputError):
    """A checkpoint or weights file cannot be read or does not match the model."""
