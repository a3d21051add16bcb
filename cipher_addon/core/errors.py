"""The errors CIPHER raises on purpose. The CLI and the add-on print them as one line, without a traceback."""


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
