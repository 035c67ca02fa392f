"""The one error type users see: a ValueError that names the offending field."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad input, reported in one line that names the field (a dotted config key or an argument)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


class RunStopped(RuntimeError):
    """A closed-loop run stopped on something unusable at run time (a non-finite measurement,
    estimate or torque); the message says at which time."""


class Notice(UserWarning):
    """Something a user should know that does not stop the run (a joint locked by default, a
    substep count raised, a model difference found at start-up). Issued through `warnings`, so a
    library user can filter it; the CLI prints each as one line on stderr."""


def notify(message: str) -> None:
    """Issue `message` as a `Notice` (one line)."""
    import warnings

    warnings.warn(" ".join(message.split()), Notice, stacklevel=3)
