"""Exceptions that reach the user as one clear line."""


class ChadetError(Exception):
    """Base class: every message names the offending input and what was expected."""


class DataError(ChadetError, ValueError):
    """A dataset file or folder is missing, corrupt or not in the expected format."""


class CheckpointError(ChadetError, ValueError):
    """A checkpoint or weights file cannot be read or does not match the model."""
