"""The errors CIPHER raises on purpose. The CLI and the add-on print them as one line, without a traceback."""
from __future__ import annotations

import sys
from typing import Callable


class CipherError(Exception):
    """Base of every expected failure: bad input, bad parameters, refused overwrite."""


class ConfigError(CipherError, ValueError):
    """A parameter is invalid; the message names it."""


class InputError(CipherError):
    """An input file or folder is missing, unreadable or malformed."""


class OutputExistsError(CipherError):
    """The output already exists and overwriting was not asked for."""


class Cancelled(CipherError):
    """The user cancelled a long run (Ctrl-C, Esc, or a progress callback returning False)."""


def run_cli_command(prog: str, command: Callable[[], int]) -> int:
    """Run a CLI command -> its exit status: a ``CipherError`` is one line on stderr and 2, an ``OSError`` (a
    folder that cannot be written, a full disk; what is written so far stays whole) one line and 1, Ctrl-C 130."""
    try:
        return command()
    except CipherError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
