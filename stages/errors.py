"""The project's own errors, those a user fixes (params, a missing or malformed file), and the
command line's handling of them: one line `error: <message>`, exit status 1; a traceback stays for bugs."""

from __future__ import annotations

import sys
from collections.abc import Callable


class InputError(Exception):
    """A bad input: a params key, a file, a shape. The message names it and what was expected."""


class MissingFileError(InputError, FileNotFoundError):
    """An input file or folder is not there (usually: an upstream stage has not run)."""


class BadFileError(InputError, ValueError):
    """An input file is there but is not what the stage reads (truncated, other columns, other grid)."""


class BusyError(InputError):
    """Another live process is writing the same outputs (it holds their lock file)."""


def run_cli(main: Callable[[], object]) -> None:
    """Run a stage's `main`; an InputError becomes one line on stderr and exit status 1."""
    try:
        main()
    except InputError as e:
        sys.exit("error: " + " ".join(str(e).split()))
