"""Output files: checked before any work, written atomically (a temporary file in the same folder,
then a rename), so a failed or interrupted run leaves no partial file and two runs writing the
same file at once leave one complete file."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Sequence

from npgmv_robotics.errors import ConfigError

__all__ = ["plot_formats", "check_output", "atomic_output", "say_wrote"]


def plot_formats() -> tuple[str, ...]:
    """The file suffixes a figure of app/report.py can be saved as (.png, .pdf, .svg, ...)."""
    from npgmv_robotics.app.report import new_figure

    return tuple(f".{s}" for s in new_figure().canvas.get_supported_filetypes())


def check_output(path: str | None, key: str, suffixes: Sequence[str]) -> None:
    """Refuse, before any work, an empty path, a suffix not in `suffixes`, a folder that does
    not exist or cannot be written, or a path that is a directory."""
    if path is None:
        return
    if not path.strip():
        raise ConfigError(key, "is empty: give a file name")
    if os.path.isdir(path):
        raise ConfigError(key, f"{path!r} is a directory")
    if not path.lower().endswith(tuple(suffixes)):
        raise ConfigError(key, f"{path!r} must end in {', '.join(suffixes)}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ConfigError(key, f"folder {folder!r} does not exist")
    if not os.access(folder, os.W_OK):
        raise ConfigError(key, f"folder {folder!r} is not writable")


@contextlib.contextmanager
def atomic_output(path: str, key: str = "output") -> Iterator[str]:
    """Yield a temporary path (same folder, same suffix) to write; on success it replaces
    `path`, on any failure it is removed. I/O errors become one ConfigError naming `path`."""
    folder, name = os.path.split(os.path.abspath(path))
    stem, suffix = os.path.splitext(name)
    tmp = os.path.join(folder, f".{stem}.{os.getpid()}.{id(path):x}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(key, f"cannot write {path!r}: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)


def say_wrote(path: str, quiet: bool = False) -> None:
    if not quiet:
        print(f"npgmv-robotics: wrote {path}", file=sys.stderr, flush=True)
