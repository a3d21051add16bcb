"""Optional packages: torch (the renderer, the refinement, the segmenter) is not bundled with the Blender extension;
what needs it says so instead of failing. And the thread settings of torch and of numpy's BLAS, for code that
deals its own work to Python threads."""
from __future__ import annotations

import ctypes
import glob
import importlib.util
import os
import sys
import threading
from contextlib import contextmanager
from functools import lru_cache

TORCH_INSTALL = "{python} -m pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"


def torch_available() -> bool:
    return importlib.util.find_spec("torch") is not None


def torch_hint() -> str:
    """The command that installs torch into this Python."""
    return TORCH_INSTALL.format(python=sys.executable)


@contextmanager
def torch_single_threaded():
    """torch single-threaded within (its thread count restored after; nothing changes when it is 1 already, so
    threads started inside may use it too). Code that deals its own work to Python threads runs in it: torch's
    OpenMP threads wait for each other by spinning, which on a loaded machine costs more than they gain."""
    import torch

    before = torch.get_num_threads()
    if before > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if before > 1:
            torch.set_num_threads(before)


def import_torch_in_background() -> threading.Thread | None:
    """Start importing torch in a daemon thread (None when it is not installed or already imported): torch's import
    takes seconds of mostly file reading and unpacking, which can run while the pair selection decodes the video
    (OpenCV releases the GIL); a later ``import torch`` waits for it to finish instead of starting again."""
    if "torch" in sys.modules or not torch_available():
        return None

    def load():
        try:
            importlib.import_module("torch")
        except Exception:                                                # the later import says what is wrong
            pass

    thread = threading.Thread(target=load, name="import torch", daemon=True)
    thread.start()
    return thread


_BLAS_THREAD_SETTERS = (("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
                        ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
                        ("openblas_set_num_threads", "openblas_get_num_threads"))
"""(set, get) of the thread count in the OpenBLAS builds numpy's wheels bundle (64-bit integer builds first)."""


@lru_cache(maxsize=1)
def _numpy_blas_threads():
    """(set, get) C functions of the OpenBLAS bundled with numpy (``numpy.libs`` on Linux and Windows, ``.dylibs`` on
    macOS), or None: another BLAS (Blender's numpy, a system build) is left as it is."""
    import numpy

    here = os.path.dirname(numpy.__file__)
    for path in sorted(glob.glob(os.path.join(here, os.pardir, "numpy.libs", "*openblas*"))
                       + glob.glob(os.path.join(here, ".dylibs", "*openblas*"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _BLAS_THREAD_SETTERS:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                setter, getter = getattr(lib, set_name), getattr(lib, get_name)
                setter.argtypes, getter.restype = [ctypes.c_int], ctypes.c_int
                return setter, getter
    return None


@contextmanager
def blas_single_threaded():
    """numpy's BLAS (OpenBLAS, when numpy bundles it) single-threaded within, restored after; nothing changes for
    another BLAS. Code that deals its own work to two Python threads runs in it: OpenBLAS splits even small products
    (the pipe fit's 9 x 3000 weighted sums, 250 a pass) over its own threads, which then wait for each other
    (fit_pipe on 3000 points, same process, load 8: 0.19-0.22 s CPU single-threaded, 0.21-0.43 s with 2 threads).
    Sums come out in another order than with several threads: results change in the last digits (1e-12 relative)."""
    functions = _numpy_blas_threads()
    before = functions[1]() if functions else 1
    if before > 1:
        functions[0](1)
    try:
        yield
    finally:
        if before > 1:
            functions[0](before)
