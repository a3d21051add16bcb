"""An external reconstruction command that misbehaves (``cipher reconstruct --backend``): one that hangs, one that
is running when cipher is stopped by a signal, one that prints bytes that are not UTF-8, one whose extra output
has the name of a user's file. The backends are small Python scripts run for real."""
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cipher.cipher_addon.cli import main
from cipher.cipher_addon.core.io.gaussians import Gaussians
from cipher.cipher_addon.core.io.gaussians_ply import read_gaussians, write_gaussians

BACKEND = r'''
import os, shutil, subprocess, sys, time
mode, template, out = sys.argv[1], sys.argv[2], sys.argv[3]
if mode == "hang":  # a child of its own (holding the output pipes) and then nothing
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    with open(os.path.join(os.path.dirname(template), "pids.tmp"), "w") as f:
        f.write(f"{os.getpid()} {child.pid}")
    os.replace(os.path.join(os.path.dirname(template), "pids.tmp"), os.path.join(os.path.dirname(template), "pids"))
    time.sleep(600)
if mode == "escape":  # a child in a session of its own, out of reach of the group kill, holding the pipes
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"], start_new_session=True)
    with open(os.path.join(os.path.dirname(template), "escaped"), "w") as f:
        f.write(str(child.pid))
    time.sleep(600)
if mode == "not utf-8":
    sys.stdout.buffer.write(b"progress \xff\xfe\x80 50%\n")
    sys.stdout.flush()
if mode == "fail not utf-8":
    sys.stderr.buffer.write(b"CUDA error \xff\xfe\x80 out of memory\n")
    sys.exit(3)
for name in os.listdir(template):
    shutil.copy(os.path.join(template, name), out)
'''


@pytest.fixture
def backend(tmp_path):
    """-> f(mode): a --backend command; its outputs (a valid gaussians.ply, cameras.json and notes.txt) come from a
    template folder."""
    template = tmp_path / "template"
    template.mkdir()
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    write_gaussians(template / "gaussians.ply", Gaussians(
        means=np.arange(12, dtype=np.float32).reshape(4, 3), scales=np.full((4, 3), 0.1, np.float32),
        rotations=q.astype(np.float32), opacities=np.full(4, 0.5, np.float32), sh=np.zeros((4, 1, 3), np.float32)))
    eye = np.eye(4).tolist()
    (template / "cameras.json").write_text(json.dumps({
        "fl_x": 100, "fl_y": 100, "cx": 32, "cy": 24, "w": 64, "h": 48,
        "frames": [{"file_path": "a.png", "transform_matrix": eye}, {"file_path": "b.png", "transform_matrix": eye}]}))
    (template / "notes.txt").write_text("the backend's notes")
    script = tmp_path / "backend.py"
    script.write_text(BACKEND)
    return lambda mode: (f"{shlex.quote(sys.executable)} {shlex.quote(str(script))} {shlex.quote(mode)} "
                         f"{shlex.quote(str(template))} {{out}}")


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith(".backend-"))


def wait_gone(pid: int, within_s: float = 20) -> bool:
    """Whether process ``pid`` has ended (and been reaped) within ``within_s`` seconds."""
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        if open(f"/proc/{pid}/stat").read().split(") ")[1].startswith("Z"):  # ended, its parent not yet reaping
            return True
        time.sleep(0.1)
    return False


def test_a_hanging_backend_is_stopped_at_its_time_limit_with_what_it_started(backend, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["reconstruct", "a.png", "b.png", "--out", str(out), "--backend", backend("hang")]
    assert main(args + ["--backend-timeout", "1.5"]) == 2
    assert "the backend was still running after 1.5 s, its time limit, and was stopped" in capsys.readouterr().err
    assert leftovers(out) == [] and not any(out.iterdir())
    assert all(wait_gone(int(pid)) for pid in (tmp_path / "pids").read_text().split()), "the backend lives on"
    assert main(args + ["--backend-timeout", "-1"]) == 2
    assert "backend_timeout must be >= 0" in capsys.readouterr().err


def test_a_child_that_escaped_the_group_does_not_keep_cipher_waiting(backend, tmp_path, capsys):
    """The backend's child left its process group and holds the output pipes: cipher still stops the backend
    at its limit and returns (after at most KILL_GRACE_S on the pipes), naming the limit."""
    out = tmp_path / "out"
    try:
        assert main(["reconstruct", "a.png", "b.png", "--out", str(out), "--backend", backend("escape"),
                     "--backend-timeout", "1"]) == 2
        assert "its time limit, and was stopped" in capsys.readouterr().err
        assert leftovers(out) == []
    finally:
        if (tmp_path / "escaped").exists():
            os.kill(int((tmp_path / "escaped").read_text()), signal.SIGKILL)


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_removes_the_temporary_folder_and_ends_the_backend(backend, tmp_path, stop):
    out = tmp_path / "out"
    # As from a terminal: a test run started in the background (nohup ... &) ignores SIGINT, and a child
    # inherits an ignored signal, so cipher's Ctrl-C handling is given SIGINT's default back.
    cipher = subprocess.Popen([sys.executable, "-m", "cipher.cipher_addon.cli", "reconstruct", "a.png", "b.png",
                               "--out", str(out), "--backend", backend("hang")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    end = time.monotonic() + 60
    while not (tmp_path / "pids").exists():
        assert time.monotonic() < end and cipher.poll() is None, cipher.communicate()
        time.sleep(0.1)
    pids = [int(p) for p in (tmp_path / "pids").read_text().split()]
    assert len(leftovers(out)) == 1
    cipher.send_signal(stop)
    _, err = cipher.communicate(timeout=30)
    assert cipher.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert leftovers(out) == []
    assert all(wait_gone(pid) for pid in pids), "the backend or its child outlived cipher"


def test_output_that_is_not_utf8_is_shown_not_a_traceback(backend, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reconstruct", "a.png", "b.png", "--out", str(out), "--backend", backend("fail not utf-8")]) == 2
    err = capsys.readouterr().err
    assert "the backend exited with status 3: CUDA error \ufffd\ufffd\ufffd out of memory" in err
    assert main(["reconstruct", "a.png", "b.png", "--out", str(out), "--backend", backend("not utf-8")]) == 0
    assert len(read_gaussians(out / "gaussians.ply")) == 4


def test_an_extra_output_never_replaces_a_users_file(backend, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("my own notes")
    assert main(["reconstruct", "a.png", "b.png", "--out", str(out), "--backend", backend("ok")]) == 2
    err = capsys.readouterr().err
    assert "the backend wrote notes.txt, and" in err and "nothing was moved" in err
    assert (out / "notes.txt").read_text() == "my own notes"
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    # Into a folder of its own it delivers the extra file; a reconstruction it made there is replaced with
    # --overwrite, but its extra file, once there, is the user's like any other.
    fresh = tmp_path / "fresh"
    assert main(["reconstruct", "a.png", "b.png", "--out", str(fresh), "--backend", backend("ok")]) == 0
    assert (fresh / "notes.txt").read_text() == "the backend's notes"
    (fresh / "notes.txt").unlink()
    assert main(["reconstruct", "a.png", "b.png", "--out", str(fresh), "--backend", backend("ok"),
                 "--overwrite"]) == 0
    assert sorted(p.name for p in fresh.iterdir()) == ["cameras.json", "gaussians.ply", "notes.txt"]
