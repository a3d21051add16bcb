"""Long work outside Blender's main loop, the way Blender's extension manager does it: one mechanism for every
CIPHER operator that takes longer than a moment.

- ``ThreadJob``: pure-Python work (selection, reconstruction, comparison) in a background thread. numpy, OpenCV
  and torch release the GIL, so Blender's UI stays responsive. The work receives a ``Progress`` callback
  (``core.base.progress``) that stores (stage, done, total) and returns False once a cancel was requested, so the
  core raises ``Cancelled`` at its next report. The thread never touches ``bpy`` (which is not thread-safe):
  it returns a plain value that the operator applies to the scene on the main thread.
- ``ProcessJob``: work that needs a Blender of its own (rendering a dataset reads a fresh factory file, which
  would replace the user's scene) runs in a child process; a reader thread parses the progress lines the CLI's
  ``ProgressBar`` prints on stderr (``stage [###   ] done/total``) and keeps the other lines for the error
  message. Cancelling terminates the child.
- ``JobOperator``: an operator mixin. ``invoke`` from the UI starts the job, adds a 0.1 s timer and runs
  modal: each tick shows the progress in the status bar and the window manager's progress indicator; Esc asks
  the job to cancel; when the job ends, the outcome is applied (``finish``, main thread) or reported. When
  ``bpy.app.background`` is True, or the operator runs through ``execute`` (``bpy.ops...()`` from Python), the
  same job runs blocking in the calling thread.

Outcomes: a ``CipherError`` becomes one ``self.report({'ERROR'}, message)`` and ``{'CANCELLED'}``; any other
exception is reported as ``TypeName: message`` (never a bare traceback); ``Cancelled`` is reported as
'Cancelled' and nothing in the scene changes (``finish`` is not called).
"""
from __future__ import annotations

import collections
import os
import re
import subprocess
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

from ..core.base.errors import Cancelled, CipherError

DONE, CANCELLED, FAILED = "done", "cancelled", "failed"
TIMER_STEP = 0.1
"""Seconds between two looks at a running job (the modal timer, and the blocking wait)."""
KILL_AFTER = 5.0
"""Seconds a terminated child process gets to exit before it is killed."""


@dataclass
class Outcome:
    """How a job ended: ``status`` DONE (``value`` is the work's result), CANCELLED or FAILED (``message``)."""
    status: str
    value: Any = None
    message: str = ""


def describe(error: BaseException) -> str:
    """One line for the user: a CIPHER error's own message, else ``TypeName: message``."""
    if isinstance(error, CipherError):
        return str(error) or type(error).__name__
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


# ------------------------------------------------------------------------------------------------ jobs
class Job:
    """Common interface: ``start()``, ``finished``, ``progress`` (stage, done, total) or None, ``reported``,
    ``cancel()``, ``outcome`` (once finished) and ``run()`` (the blocking variant: start, wait, outcome)."""
    label = "CIPHER"

    def __init__(self, label: str | None = None):
        self.label = label or self.label
        self.progress: tuple[str, int, int] | None = None
        self.reported = threading.Event()
        """Set at the first progress report, or when the work ended without one (a wait on it always returns)."""
        self.cancel_requested = False
        self.outcome: Outcome | None = None
        self.echo: Callable | None = None
        """Optional ``Progress``-like callback that also gets every progress report (a text progress bar in
        background mode). Called from the job's thread: it must not touch bpy."""

    def status_text(self) -> str:
        """One line for the status bar."""
        if self.cancel_requested:
            return f"{self.label}: cancelling..."
        if self.progress is None:
            return f"{self.label}: starting (Esc to cancel)"
        stage, done, total = self.progress
        return f"{self.label}: {stage} {done}/{total} (Esc to cancel)"

    def fraction(self) -> float:
        """Progress of the current stage in [0, 1]."""
        if self.progress is None or not self.progress[2]:
            return 0.0
        return min(max(self.progress[1] / self.progress[2], 0.0), 1.0)

    def _report(self, stage: str, done: int, total: int) -> None:
        self.progress = (str(stage), int(done), int(total))
        self.reported.set()
        if self.echo is not None:
            self.echo(stage, done, total)


class ThreadJob(Job):
    """``work(progress) -> value`` in a daemon thread (``start``) or in the calling thread (``run``)."""

    def __init__(self, work: Callable[[Callable], Any], label: str | None = None):
        super().__init__(label)
        self.work = work
        self._cancel = threading.Event()
        self._thread: threading.Thread | None = None

    def progress_callback(self, stage: str, done: int, total: int) -> bool:
        """The ``Progress`` handed to the work: records the state; False (stop) once cancel was asked."""
        self._report(stage, done, total)
        return not self._cancel.is_set()

    def _target(self) -> None:
        try:
            value = self.work(self.progress_callback)
        except Cancelled:
            self.outcome = Outcome(CANCELLED, message="Cancelled")
        except Exception as e:  # reported to the user; the thread must never die with a bare traceback
            self.outcome = Outcome(FAILED, message=describe(e))
        else:  # asked to stop but finished all the same: still nothing is applied
            self.outcome = Outcome(CANCELLED, message="Cancelled") if self._cancel.is_set() else Outcome(DONE, value)
        finally:
            self.reported.set()

    def start(self) -> "ThreadJob":
        self._thread = threading.Thread(target=self._target, name=f"cipher-{self.label}", daemon=True)
        self._thread.start()
        return self

    @property
    def finished(self) -> bool:
        return self.outcome is not None and (self._thread is None or not self._thread.is_alive())

    def cancel(self) -> None:
        self.cancel_requested = True
        self._cancel.set()

    def wait(self, timeout: float | None = None) -> Outcome | None:
        if self._thread is not None:
            self._thread.join(timeout)
        return self.outcome if self.finished else None

    def run(self) -> Outcome:
        """Blocking: the work in the calling thread."""
        self._target()
        return self.outcome


PROGRESS_LINE = re.compile(r"^\s*(?P<stage>\S.*?) \[[# ]*\] (?P<done>\d+)/(?P<total>\d+)")
"""A line of ``core.base.progress.ProgressBar``: ``    rendering [#####      ] 5/17 0.16 s each``."""
NOISE = ("EGL Error", "WARNING CUEW", "Color management:")
"""stderr lines of Blender that say nothing about the job (kept out of error messages)."""


def parse_progress(line: str) -> tuple[str, int, int] | None:
    """(stage, done, total) of a progress-bar line, else None."""
    m = PROGRESS_LINE.match(line)
    return (m["stage"], int(m["done"]), int(m["total"])) if m else None


def error_message(lines: list[str], returncode: int) -> str:
    """The message of a failed child: its last ``error:`` line (a CLI's one-line error, prefix dropped),
    else the last exception line of a traceback, else its last line, with the exit status."""
    useful = [ln.strip() for ln in lines if ln.strip() and not ln.strip().startswith(NOISE)]
    for ln in reversed(useful):
        if ": error: " in ln:
            return ln.split(": error: ", 1)[1]
    for ln in reversed(useful):
        if re.match(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt)\b", ln):
            return f"{ln} (exit status {returncode})"
    tail = f": {useful[-1]}" if useful else ""
    return f"the process exited with status {returncode}{tail}"


class ProcessJob(Job):
    """A child process (``argv``), progress parsed from its stderr, terminated by ``cancel``.

    ``on_exit(returncode)`` runs (in the thread that notices the end) after the child exited, e.g. to remove
    a temporary folder. The value of a successful outcome is the child's stderr lines that were not progress."""

    def __init__(self, argv: list[str], label: str | None = None, env: dict | None = None, cwd: str | None = None,
                 on_exit: Callable[[int], None] | None = None):
        super().__init__(label)
        self.argv, self.env, self.cwd, self.on_exit = [str(a) for a in argv], env, cwd, on_exit
        self.lines: collections.deque[str] = collections.deque(maxlen=200)
        self._proc: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None
        self._terminated_at: float | None = None

    def start(self) -> "ProcessJob":
        try:
            self._proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.PIPE, env=self.env, cwd=self.cwd)
        except OSError as e:
            self.outcome = Outcome(FAILED, message=f"cannot start {self.argv[0]}: {e.strerror or e}")
            self._exited(-1)
            self.reported.set()
            return self
        self._reader = threading.Thread(target=self._read, name=f"cipher-{self.label}-stderr", daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        """Split the child's stderr on CR and LF (the progress bar redraws with CR)."""
        stream, pending = self._proc.stderr, b""
        while True:
            chunk = os.read(stream.fileno(), 65536)
            if not chunk:
                break
            pending += chunk
            *complete, pending = re.split(rb"[\r\n]", pending)
            for raw in complete:
                self._line(raw.decode("utf-8", "replace"))
        if pending:
            self._line(pending.decode("utf-8", "replace"))
        stream.close()
        self.reported.set()  # the child closed its stderr: it ended, or will report nothing more

    def _line(self, line: str) -> None:
        state = parse_progress(line)
        if state is not None:
            self._report(*state)
        elif line.strip():
            self.lines.append(line.rstrip())

    @property
    def finished(self) -> bool:
        if self.outcome is not None:
            return True
        if self._proc is None:
            return False
        if self._proc.poll() is None:
            if self._terminated_at is not None and time.monotonic() - self._terminated_at > KILL_AFTER:
                self._proc.kill()
            return False
        if self._reader is not None:
            self._reader.join(1.0)
        rc = self._proc.returncode
        if self.cancel_requested:
            self.outcome = Outcome(CANCELLED, message="Cancelled")
        elif rc == 0:
            self.outcome = Outcome(DONE, list(self.lines))
        else:
            self.outcome = Outcome(FAILED, message=error_message(list(self.lines), rc))
        self._exited(rc)
        return True

    def _exited(self, returncode: int) -> None:
        if self.on_exit is not None:
            try:
                self.on_exit(returncode)
            finally:
                self.on_exit = None

    def cancel(self) -> None:
        self.cancel_requested = True
        if self._proc is not None and self._proc.poll() is None and self._terminated_at is None:
            self._proc.terminate()
            self._terminated_at = time.monotonic()

    def wait(self, timeout: float | None = None) -> Outcome | None:
        end = None if timeout is None else time.monotonic() + timeout
        while not self.finished:
            if end is not None and time.monotonic() > end:
                return None
            time.sleep(TIMER_STEP)
        return self.outcome

    def run(self) -> Outcome:
        """Blocking: start and wait; Ctrl-C (KeyboardInterrupt) cancels the child."""
        self.start()
        try:
            return self.wait()
        except KeyboardInterrupt:
            self.cancel()
            return self.wait()


# ---------------------------------------------------------------------------------------------- operators
_active: list = []
"""The job a modal CIPHER operator is running (at most one at a time)."""


def busy() -> bool:
    """Whether a CIPHER job runs modally now (operators' ``poll`` refuses a second one)."""
    return bool(_active)


def cancel_all() -> None:
    """Ask the running job to stop (e.g. before another file is loaded)."""
    for job in list(_active):
        job.cancel()


class JobOperator:
    """Mixin for ``bpy.types.Operator``: subclasses define ``make_job(context) -> Job`` (check the inputs and
    raise ``CipherError`` for bad ones: nothing has started yet) and ``finish(context, value) -> set``, which
    applies a successful result to the scene on the main thread (it may raise ``CipherError`` too, before it
    changes anything). ``cancelled(context, outcome)`` may add to the 'Cancelled' report."""

    @classmethod
    def poll(cls, context):
        return not busy()

    # -- the subclass's part
    def make_job(self, context) -> Job:
        raise NotImplementedError

    def finish(self, context, value) -> set:
        raise NotImplementedError

    def cancelled_message(self, context, outcome: Outcome) -> str:
        return "Cancelled"

    # -- Blender's part
    def invoke(self, context, event):
        if bpy_background() or context.window is None:
            return self.execute(context)
        try:
            job = self.make_job(context)
        except Exception as e:
            return self._failed(describe(e))
        job.start()
        if job.finished and job.outcome is not None and job.outcome.status == FAILED:
            return self._conclude(context, job.outcome)
        wm = context.window_manager
        self._job = job
        self._timer = wm.event_timer_add(TIMER_STEP, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        _active.append(job)
        self._show(context)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
            self._show(context)
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if not job.finished:
            self._show(context)
            return {"PASS_THROUGH"}
        self._cleanup(context)
        return self._conclude(context, job.outcome)

    def cancel(self, context):
        """Blender ends the modal operator (a file is loaded, the window closes): stop the job."""
        job = getattr(self, "_job", None)
        if job is not None:
            job.cancel()
            self._cleanup(context)

    def execute(self, context):
        try:
            job = self.make_job(context)
        except Exception as e:
            return self._failed(describe(e))
        if bpy_background():
            from ..core.base.progress import ProgressBar

            job.echo = ProgressBar()
        return self._conclude(context, job.run())

    # -- helpers
    def _show(self, context) -> None:
        job = self._job
        if context.workspace is not None:
            context.workspace.status_text_set(job.status_text())
        context.window_manager.progress_update(int(round(100 * job.fraction())))

    def _cleanup(self, context) -> None:
        job = getattr(self, "_job", None)
        if job in _active:
            _active.remove(job)
        timer = getattr(self, "_timer", None)
        if timer is not None:
            context.window_manager.event_timer_remove(timer)
            self._timer = None
            context.window_manager.progress_end()
            if context.workspace is not None:
                context.workspace.status_text_set(None)

    def _failed(self, message: str) -> set:
        self.report({"ERROR"}, message)
        return {"CANCELLED"}

    def _conclude(self, context, outcome: Outcome) -> set:
        if outcome.status == CANCELLED:
            self.report({"WARNING"}, self.cancelled_message(context, outcome))
            return {"CANCELLED"}
        if outcome.status == FAILED:
            return self._failed(outcome.message)
        try:
            return self.finish(context, outcome.value)
        except Exception as e:
            return self._failed(describe(e))


def bpy_background() -> bool:
    import bpy

    return bool(bpy.app.background)

