"""Running a user's own command (a reconstruction backend, a segmenter) under the contracts of their modules."""
from __future__ import annotations

import shlex
import subprocess


def run_external(command: str, placeholders: dict[str, str], what: str, error: type[Exception]) -> None:
    """Run ``command`` with its ``{name}`` placeholders replaced (after splitting it like a shell, so paths with
    spaces stay one argument). Failures raise ``error`` naming ``what`` (e.g. "the backend"): a malformed command,
    one that cannot start, or a non-zero exit (with the last lines of its output)."""
    names = " ".join("{" + k + "}" for k in placeholders)
    try:
        argv = [part.format(**placeholders) for part in shlex.split(command)]
    except (ValueError, KeyError, IndexError) as e:
        raise error(f"bad command for {what} {command!r}: {e} (placeholders: {names})") from None
    if not argv:
        raise error(f"the command for {what} is empty")
    try:
        done = subprocess.run(argv, capture_output=True, text=True)
    except OSError as e:
        raise error(f"cannot run {what} {argv[0]!r}: {e}") from None
    if done.returncode != 0:
        tail = "\n".join((done.stderr or done.stdout).strip().splitlines()[-5:])
        raise error(f"{what} exited with status {done.returncode}: {tail}")
