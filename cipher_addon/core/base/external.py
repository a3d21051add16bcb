"""Running a user's own command (a reconstruction backend, a segmenter) under the contracts of their modules."""
from __future__ import annotations

import contextlib
import os
import shlex
import signal
import subprocess
import threading

STOPPING_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
"""Signals that end a run the way Ctrl-C (SIGINT) does while ``stops_as_interrupt`` is in force."""


@contextlib.contextmanager
def stops_as_interrupt():
    """While inside, ``STOPPING_SIGNALS`` raise ``KeyboardInterrupt`` as SIGINT does, so that ``finally`` blocks and
    context managers (a temporary folder) clean up before the process ends; by default they end it at once. Only
    the main thread can receive signals: elsewhere (a Blender job's thread) this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")

    previous = {s: signal.signal(s, interrupt) for s in STOPPING_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


def run_external(command: str, placeholders: dict[str, str], what: str, error: type[Exception],
                 timeout_s: float | None = None) -> None:
    """Run ``command`` with its ``{name}`` placeholders replaced (after splitting it like a shell, so paths with
    spaces stay one argument). Failures raise ``error`` naming ``what`` (e.g. "the backend"): a malformed command,
    one that cannot start, one still running after ``timeout_s`` seconds (None: no limit), or a non-zero exit
    (with the last lines of its output, decoded as UTF-8 with undecodable bytes replaced). The command runs in its
    own process group; a timeout, Ctrl-C or a ``STOPPING_SIGNALS`` signal kills the whole group (what it started
    too) before the exception goes on."""
    names = " ".join("{" + k + "}" for k in placeholders)
    try:
        argv = [part.format(**placeholders) for part in shlex.split(command)]
    except (ValueError, KeyError, IndexError) as e:
        raise error(f"bad command for {what} {command!r}: {e} (placeholders: {names})") from None
    if not argv:
        raise error(f"the command for {what} is empty")
    with stops_as_interrupt():
        try:
            process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       start_new_session=True)
        except OSError as e:
            raise error(f"cannot run {what} {argv[0]!r}: {e}") from None
        with process:
            try:
                stdout, stderr = process.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _kill(process)
                raise error(f"{what} was still running after {timeout_s:g} s, its time limit, and was "
                            "stopped") from None
            except BaseException:
                _kill(process)
                raise
    if process.returncode != 0:
        output = (stderr.strip() or stdout.strip()).decode("utf-8", "replace")
        tail = "\n".join(output.splitlines()[-5:])
        raise error(f"{what} exited with status {process.returncode}: {tail}")


KILL_GRACE_S = 5.0
"""How long a killed command's output pipes are read to their end before they are closed unread (a process it
started outside its group may hold them open)."""


def _kill(process: subprocess.Popen) -> None:
    """Kill ``process`` and its process group (POSIX; elsewhere the process alone), and reap it, never waiting
    more than ``KILL_GRACE_S`` on its pipes."""
    if hasattr(os, "killpg"):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    else:
        process.kill()
    try:
        process.communicate(timeout=KILL_GRACE_S)
    except subprocess.TimeoutExpired:
        for pipe in (process.stdout, process.stderr):
            pipe.close()
        process.wait()
