"""The errors users see, by layer.

- `ConfigError`: a bad scenario value, named by the user's dotted config key (or a CLI option).
  Raised by the scenario layer (npgmv_robotics/scenario/) and the application above it.
- `BadArgument`: a bad argument below the scenario layer (the law, the loop, the plants, the arm),
  named by the argument, as python-control names its arguments. It is a ValueError; the scenario
  layer, which knows which key an argument came from, re-raises it as a `ConfigError`
  (`ConfigError.from_argument`). Type errors below the scenario layer are plain TypeErrors.
- `RunStopped`: a run stopped on something unusable at run time.
"""

from __future__ import annotations

SHOWN_CHARS = 60  # characters of a value echoed back in a message


def one_line(text: object) -> str:
    """A message (an exception, or any text) collapsed into one line; an exception without a
    message gives its type's name."""
    line = " ".join(str(text).split())
    if not line and isinstance(text, BaseException):
        return type(text).__name__
    return line


def show(value: object, limit: int = SHOWN_CHARS) -> str:
    """repr(value) on one line, cut to `limit` characters (a 10 MB value is not echoed whole)."""
    text = one_line(repr(value))
    return text if len(text) <= limit else f"{text[: limit - 15]}... ({len(text)} chars)"


class BadArgument(ValueError):
    """A bad argument to a function or class below the scenario layer, in one line that names the
    argument (`argument`: a parameter name such as "horizon" or "Fc", or an element of a file
    given as an argument, such as a URDF's "link 'wrist'")."""

    def __init__(self, argument: str, message: str) -> None:
        self.argument = argument
        self.message = message
        super().__init__(f"{argument}: {message}")


class ConfigError(ValueError):
    """A bad input, reported in one line that names the field (a dotted config key or a CLI
    option)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    @classmethod
    def from_argument(
        cls, exc: BadArgument, keys: dict[str, str], default: str, say_argument: bool = False
    ) -> ConfigError:
        """`exc` under the config key its argument came from (`keys`: argument -> dotted key;
        `default` for an argument not in `keys`). say_argument keeps the argument's name in the
        message (where the key alone does not say which part was wrong, e.g. a URDF's link)."""
        key = keys.get(exc.argument, default)
        message = (
            f"{exc.argument}: {exc.message}" if say_argument or key == default else exc.message
        )
        if key == default and exc.argument in (default, key.rpartition(".")[2]):
            message = exc.message
        return cls(key, message)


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
