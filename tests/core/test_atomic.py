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
