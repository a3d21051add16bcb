"""Atomic writes: a write that dies leaves no half file under the target's name, and its leftovers can be found."""
import os
import signal
import subprocess
import sys

import numpy as np

from cipher.cipher_addon.core.base import atomic


def test_a_killed_write_leaves_the_old_file_whole_and_its_leftover_is_removed(tmp_path):
    target = tmp_path / "depth.npy"
    atomic.write_npy(target, np.arange(4.0))
    # A child starts rewriting the file and is killed once its temporary file holds data, before the rename.
    code = ("import os, sys, tempfile; fd, tmp = tempfile.mkstemp(dir=sys.argv[1], prefix='.depth.npy.', "
            "suffix='.tmp'); os.write(fd, b'half'); print(tmp, flush=True); sys.stdin.read()")
    child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    leftover = child.stdout.readline().strip()
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert os.path.exists(leftover) and np.array_equal(np.load(target), np.arange(4.0))
    (tmp_path / "keep.tmp").write_text("not ours: no leading dot")
    assert atomic.remove_partial_writes(tmp_path) == 1
    assert not os.path.exists(leftover) and (tmp_path / "keep.tmp").exists() and target.exists()
    assert atomic.remove_partial_writes(tmp_path / "missing") == 0


def test_written_files_take_the_umask_as_any_tool_does(tmp_path):
    """mkstemp's temporary files are 0600; renamed into place they kept it, and no one else could read them."""
    before = os.umask(0o022)
    try:
        for umask, mode in ((0o022, 0o644), (0o027, 0o640), (0o077, 0o600)):
            os.umask(umask)
            written = [atomic.write_bytes(tmp_path / f"{umask:o}.bin", b"x"),
                       atomic.write_json(tmp_path / f"{umask:o}.json", {"a": 1}),
                       atomic.write_npy(tmp_path / f"{umask:o}.npy", np.zeros(2))]
            plain = tmp_path / f"{umask:o}.open"
            plain.write_bytes(b"x")  # what Python's own open() makes
            for path in written:
                assert oct(path.stat().st_mode & 0o777) == oct(mode) == oct(plain.stat().st_mode & 0o777), path
    finally:
        os.umask(before)
    assert atomic.remove_partial_writes(tmp_path) == 0
